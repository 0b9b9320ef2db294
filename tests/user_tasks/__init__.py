"""Tasks defined outside neuroevo, as a user's package would: recipes name them by import path."""
