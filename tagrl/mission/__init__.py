"""Real missions: a mission file on a map (`file`), flown into GeoJSON, CSV and PNG
(`flight`)."""

from tagrl.mission.file import Mission, load_mission, mission_env

__all__ = ["Mission", "load_mission", "mission_env"]
