"""Closed-loop evaluation: the symbolic simulator and Bench2Drive's metrics (``metrics``)."""
