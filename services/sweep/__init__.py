"""`mrc sweep`: parameter studies on the in-process runner, over local processes or Dask."""
