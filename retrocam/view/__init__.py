"""Pictures of what retrocam sees: overlays shared by the live view, recordings and ``retrocam view``."""
