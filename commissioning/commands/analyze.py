"""``commission analyze PATH``: :func:`commissioning.api.analyze` with the operator's options, printed."""

from __future__ import annotations

from pathlib import Path

from ..api_analyze import run_analysis
from ..config import Settings, settings_limits, tuning_overrides
from ..limit_merge import CLI_NAMES
from ..method import Result
from ._common import Console


def analyze_path(path: str | Path, s: Settings, console: Console | None = None) -> Result:
    """Re-run the analysis on ``path`` (an output folder or a trace CSV); return the result.

    Limits, sample time and tuning options come from the command line / config file, else from
    the folder's result.json; a bare CSV needs ``--torque-limit --speed-limit --position-limit
    --max-step --motor-inertia`` (the sample time defaults to the median step of ``time_s``).
    The filters are placed into the slots of ``--profile`` (default: the earlier run's drive
    profile, where it is a shipped one). The outputs go to ``--out``, by default
    ``PATH-analysis`` beside ``PATH``.
    """
    return run_analysis(path, settings_limits(s), tuning_overrides(s), sample_time_s=s.sample_time,
                        out=Path(s.out) if s.out is not None else _default_out, node_id=s.node_id,
                        console=console or Console(), names=CLI_NAMES, profile=s.profile,
                        torque_constant_nm_per_a=s.torque_constant)


def _default_out(src: Path) -> Path:
    base = src if src.is_dir() else src.with_suffix("")
    return base.parent / f"{base.name}-analysis"
