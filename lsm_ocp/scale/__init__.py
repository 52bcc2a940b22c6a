"""Many traces at once on dask.distributed, sweeps over parameter grids and the `Atlas`."""
