"""Reading and writing calibfit's files: recordings (HDF5, CSV) and coefficients (JSON)."""
