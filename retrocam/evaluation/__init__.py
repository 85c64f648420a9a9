"""Detection probability against distance, as the paper measures it, on recordings and in simulation."""
