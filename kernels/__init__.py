"""Pure JAX numerics."""
