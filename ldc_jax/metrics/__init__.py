"""Image and depth metrics (NumPy, float64)."""
