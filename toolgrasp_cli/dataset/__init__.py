"""Trial datasets: records, MCAP I/O and the pandas trial table."""
