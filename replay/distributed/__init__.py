"""survey-replay on a dask.distributed cluster (the optional `survey-replay[dask]` extra).

- `cluster`: the client of a `--scheduler ADDRESS` or of a LocalCluster of `--workers N`, and
  the one-line error when dask is not installed;
- `sweep`: a `map_fn` for `crlb.design.sweep` that sends chunks of cells to the cluster;
- `batch` and `campaign`: `survey-replay batch`, one task per log through the single-run code
  path, and the campaign table of their reports;
- `slices` and `mission`: one huge mission, its images read, decoded and turned into features
  on the workers by time slices of the log, and matched there.

Nothing here is imported unless a command asks for a cluster; `dask` is imported lazily.
"""
