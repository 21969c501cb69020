"""Hand driver: one process per hand (Barrett BH8-like right, Schunk SDH2-like left)."""
