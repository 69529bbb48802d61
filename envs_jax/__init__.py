"""Pure-JAX ports of MAAC's particle tasks (filled in by the env issue)."""
