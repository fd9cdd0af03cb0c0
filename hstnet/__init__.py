"""hstnet: the HST-Net model, its trainer and the refiner (reads stores through hoidata)."""
