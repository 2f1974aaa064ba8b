"""On-disk formats: datasets (HDF5 shards), Measurement Sets, FITS images."""
