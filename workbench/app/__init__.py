"""The viser web app behind ``maple-workbench serve``: edit a scene's agents, rerun the latent
rollout, compare planner setups side by side, replay recordings.

- :mod:`~workbench.app.server`: :class:`WorkbenchApp`, the server and its clients' life cycle;
- :mod:`~workbench.app.client`: :class:`ClientView`, one browser tab (its session, panels and
  the rerun pipeline);
- the panels, one per tab of the side panel, each a class over one tab's session:
  :mod:`~workbench.app.scene_panel`, :mod:`~workbench.app.edit_panel`,
  :mod:`~workbench.app.compare_panel`, :mod:`~workbench.app.replay_panel`;
- :mod:`~workbench.app.drawing`: the 3D scene's handles, made once and mutated.

The pure parts are tested without a browser: :mod:`workbench.edits`, :mod:`workbench.views`,
:mod:`workbench.session`.
"""

from workbench.app.client import ClientView
from workbench.app.files import list_files, list_scene_files
from workbench.app.server import WorkbenchApp, is_loopback

__all__ = ["ClientView", "WorkbenchApp", "is_loopback", "list_files", "list_scene_files"]
