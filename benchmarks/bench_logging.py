"""Logging cost: encoding one trial's messages, and writing it (encoding, zstd, the flush).

The trials of a collected dataset (clouds included) are written again through
:class:`~toolgrasp_cli.dataset.mcap_io.DatasetWriter`: once with the MCAP output replaced by a
no-op (what the Foxglove and trial messages cost to build and encode), once to a real file (the
driver's whole cost a trial). Only the writer's public API and ``_McapOut.add``/``flush`` are
used, so the same script measures older code (run it with that code's ``PYTHONPATH``).

``python benchmarks/bench_logging.py DATASET.mcap`` measures a given dataset; ``run()`` (``make
bench``) collects D1's crayons first.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
REPEATS = 7
"""Passes over the trials for each figure; the median pass is reported."""


def _median_pass(recs: list[Any], write_pass: Any) -> float:
    """Median CPU seconds a trial over ``REPEATS`` passes of ``write_pass(recs)``: this process's
    CPU time (all of the work is in it), which other jobs on a shared machine disturb less than
    the wall clock."""
    times = []
    for _ in range(REPEATS):
        t0 = time.process_time()
        write_pass(recs)
        times.append((time.process_time() - t0) / len(recs))
    return statistics.median(times)


def measure(dataset: Path) -> dict[str, object]:
    """Encoding and writing time a trial, and file size a trial, for the trials of ``dataset``."""
    from toolgrasp_cli.config import load_config
    from toolgrasp_cli.dataset import mcap_io
    from toolgrasp_cli.dataset.mcap_io import DatasetWriter, finalize, read_records
    from toolgrasp_cli.world.shelf import shelf_boxes

    res = read_records(dataset, with_clouds=True)
    recs = res.records
    shelf = shelf_boxes(load_config(ROOT / "configs").world.shelf)
    with tempfile.TemporaryDirectory() as tmp:
        n = iter(range(10**6))

        def write_pass(rs: list[Any]) -> None:
            with DatasetWriter(Path(tmp) / f"{next(n)}.mcap", metadata={}, shelf=shelf) as w:
                for r in rs:
                    w.write(r)

        write_s = _median_pass(recs, write_pass)
        out = Path(tmp) / "size.mcap"
        with DatasetWriter(out, metadata=res.metadata, shelf=shelf) as w:
            for r in recs:
                w.write(r)
        finalize(out)
        size = out.stat().st_size
        real_add, real_flush = mcap_io._McapOut.add, mcap_io._McapOut.flush
        mcap_io._McapOut.add = lambda self, *a: None  # type: ignore[method-assign]
        mcap_io._McapOut.flush = lambda self: None  # type: ignore[method-assign]
        try:
            encode_s = _median_pass(recs, write_pass)
        finally:
            mcap_io._McapOut.add, mcap_io._McapOut.flush = real_add, real_flush  # type: ignore[method-assign]
    return {
        "trials": len(recs),
        "encode_ms_per_trial": round(1e3 * encode_s, 3),
        "write_ms_per_trial": round(1e3 * write_s, 3),
        "file_kb_per_trial": round(size / len(recs) / 1e3, 2),
        "file_mb": round(size / 1e6, 3),
    }


def run() -> dict[str, object]:
    from toolgrasp_cli.collect import collect

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "d1-crayons.mcap"
        collect("d1", out, config_dir=ROOT / "configs", workers=1, objects=["crayons"], seed=0)
        return measure(out)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("dataset", type=Path)
    for k, v in measure(ap.parse_args().dataset).items():
        print(f"{k}: {v}")
    sys.exit(0)
