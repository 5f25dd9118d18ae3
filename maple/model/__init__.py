"""The MAPLE model (paper, Architecture): encoders, backbones, heads and planners."""

from maple.model.config import ModelConfig
from maple.model.maple import Context, MapleModel, count_parameters
from maple.model.planner import default_planner

__all__ = ["Context", "MapleModel", "ModelConfig", "count_parameters", "default_planner"]
