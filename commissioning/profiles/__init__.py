"""Drive profiles: what a drive family is, for the tool and the simulator alike
(docs/drive-profiles.md).

    from commissioning.profiles import load_profile, find_profile, resolve_units, tuning_writes
    p = load_profile("sim")            # a shipped name, or a path to a TOML file
    units = resolve_units(p, values_read_from_the_drive)
    plan = tuning_writes(p, kp, ti, design.biquads, units, sample_time_s)
"""

from .loader import PROFILE_DIR, find_profile, load_profile, parse_profile, shipped_profiles
from .model import (
    CycleSpec,
    DriveProfile,
    FilterSlot,
    FineTorque,
    Gain,
    ObjectRef,
    PdoMap,
    PositionSpec,
    StoreSpec,
    TorqueSpec,
    VelocityLoopSpec,
    VelocitySpec,
)
from .tuning import (
    DriveTuning,
    NotPlaced,
    Placement,
    PlacedFilter,
    TuningPlan,
    place_filters,
    read_tuning,
    realise,
    slot_filter,
    slot_values,
    tuning_writes,
    ProfileSlots,
)
from .units import DriveUnits, cycle_time_s, cycle_values, objects_to_read, resolve_units, velocity_si_unit_rad_s

__all__ = [
    "PROFILE_DIR",
    "CycleSpec",
    "DriveProfile",
    "DriveTuning",
    "DriveUnits",
    "FilterSlot",
    "FineTorque",
    "Gain",
    "NotPlaced",
    "ObjectRef",
    "PdoMap",
    "PlacedFilter",
    "Placement",
    "PositionSpec",
    "StoreSpec",
    "TorqueSpec",
    "TuningPlan",
    "VelocityLoopSpec",
    "VelocitySpec",
    "cycle_time_s",
    "cycle_values",
    "find_profile",
    "load_profile",
    "objects_to_read",
    "parse_profile",
    "place_filters",
    "read_tuning",
    "realise",
    "resolve_units",
    "shipped_profiles",
    "slot_filter",
    "slot_values",
    "tuning_writes",
    "ProfileSlots",
    "velocity_si_unit_rad_s",
]
