"""Live prediction: the online model and its worker process (`sov record --predict`, `sov predict`)."""
