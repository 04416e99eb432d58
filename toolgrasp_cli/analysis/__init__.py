"""Analyses of datasets and models, as in the paper (Sec. IV)."""
