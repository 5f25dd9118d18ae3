"""Scenes: the typed scene model, its JSON format and the built-in scenario generator."""

from maple.scene.io import load_scene, save_scene, scene_files
from maple.scene.types import (
    DT,
    Ability,
    AgentTracks,
    AgentType,
    Behavior,
    Command,
    Lane,
    LaneType,
    LightState,
    Role,
    Scene,
    SceneMap,
    SceneMeta,
    StopLine,
    StopSign,
    TrafficLight,
    TrafficStatus,
)

__all__ = [
    "DT", "Ability", "AgentTracks", "AgentType", "Behavior", "Command", "Lane", "LaneType",
    "LightState", "Role", "Scene", "SceneMap", "SceneMeta", "StopLine", "StopSign",
    "TrafficLight", "TrafficStatus", "load_scene", "save_scene", "scene_files",
]
