"""The MAPLE debugging workbench: Rerun recordings and a viser web app over rollout traces."""
