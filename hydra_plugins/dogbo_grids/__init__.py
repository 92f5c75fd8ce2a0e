"""dogbo's Hydra sweeper plugin: a union of Cartesian grids (``hydra/sweeper=grids``)."""
