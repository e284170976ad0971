"""Vision for thermographic monitoring (SPEC §4.3-4.4): pinhole cameras, image features and
their interaction matrices, the JAX image pipeline and the synthetic thermal camera."""
