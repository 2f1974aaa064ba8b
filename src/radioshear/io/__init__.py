"""On-disk formats, each written here and only here: atomic writes and the one JSON writer
(:mod:`.atomic`), datasets (HDF5 shards, :mod:`.dataset`), shear runs (:mod:`.shear_run`),
benchmark tables (:mod:`.tables`), Measurement Sets (:mod:`.ms`), FITS images
(:mod:`.fits`)."""
