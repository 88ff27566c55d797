"""fefarm FE foot model (pure core) and the FE worker process shell."""
