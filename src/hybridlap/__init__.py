"""hybridlap: minimum-lap-time toolkit for small hybrid race cars.

One vehicle model and one track model, shared by a quasi-steady-state solver
(:mod:`qss`) and a minimum-time optimal-control solver (:mod:`ocp`).
"""

from .errors import InputError
from .importers import bundled_tracks, load_track
from .params import Vehicle, bundled_vehicles, load_vehicle, vehicle_from_dict
from .result import CHANNELS, LapResult
from .track import Track

__version__ = "0.2.0"

__all__ = [
    "CHANNELS",
    "InputError",
    "LapResult",
    "Track",
    "Vehicle",
    "__version__",
    "bundled_tracks",
    "bundled_vehicles",
    "load_track",
    "load_vehicle",
    "vehicle_from_dict",
]
