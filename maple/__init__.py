"""MAPLE: latent multi-agent rollouts for end-to-end driving (training library)."""

__version__ = "0.1.0"
