"""Command-line clients of the cell (guarded move, demo): bus clients, not services."""
