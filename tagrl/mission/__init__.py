"""Real missions: the mission file (`schema`) on its local plane (`projection`), the world that
flies it (`world`), flown into GeoJSON, CSV and PNG (`flight`, `tagrl plan`) or step by step by
real UAVs (`session`); OpenDrift's trajectories in (`opendrift`)."""

from tagrl.mission.schema import Mission, load_mission, mission_from
from tagrl.mission.world import MissionWorld, mission_world

__all__ = ["Mission", "MissionWorld", "load_mission", "mission_from", "mission_world"]
