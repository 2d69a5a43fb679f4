"""The studio's panels, one per tab of the workflow (issue 6)."""

from app.viewer.panels.demos import DemosPanel
from app.viewer.panels.goal import GoalPanel
from app.viewer.panels.library import LibraryPanel
from app.viewer.panels.mark import MarkPanel
from app.viewer.panels.replay import ReplayPanel
from app.viewer.panels.scrub import ScrubPanel
from app.viewer.panels.train import TrainPanel

__all__ = ["DemosPanel", "GoalPanel", "LibraryPanel", "MarkPanel", "ReplayPanel", "ScrubPanel",
           "TrainPanel"]
