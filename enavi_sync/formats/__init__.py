"""The file formats enavi_sync owns: the HDF5 episode file and the dataset folder with its manifest."""
