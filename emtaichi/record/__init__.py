"""Recording layers: HDF5 (the record of truth) and rerun (streaming review)."""
