"""Many independent runs (simulations, replays) at once on a Dask cluster, each result kept as it
arrives so that an interrupted batch resumes where it stopped (`engine.run_batch`)."""
