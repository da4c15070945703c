"""The paper's experiments: the sweep grid, its two backends (local processes, Ray Tune), one
trial, and reading run folders back (results)."""
