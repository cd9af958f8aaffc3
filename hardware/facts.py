"""Typed access to ``unconfirmed.toml``: the protocol facts and limits to check on the real units."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from hardware.errors import ConfigurationError

FACTS_FILE = "unconfirmed.toml"


@dataclass(frozen=True)
class BarrettFacts:
    baud: int
    bytesize: int
    parity: str
    stopbits: int
    prompt: str
    line_end: str
    reset_banner: str
    read_timeout_s: float
    per_char_timeout_s: float
    stop_reply_timeout_s: float
    control_period_s: float
    velocity_min: int
    velocity_max: int
    hsg_disable_min: int
    finger_counts_max: int
    spread_counts_max: int
    stop_during_move: bool
    error_bits: dict[int, str]


@dataclass(frozen=True)
class AdeptFacts:
    motion_port: int
    system_port: int
    byte_order: str
    cart_line_msg_type: int
    cart_pose_msg_type: int
    brake_reset_msg_type: int
    heartbeat_period_s: float
    watchdog_timeout_s: float
    reconnect_period_s: float
    pose_poll_period_s: float
    connect_timeout_s: float
    reply_timeout_s: float
    motion_reply_margin_s: float
    accel_100pct_mm_s2: float
    tool_pitch_deg: float
    cart_line_results: dict[int, str]


@dataclass(frozen=True)
class CobraLimits:
    link1_mm: float
    link2_mm: float
    joint1_deg: tuple[float, float]
    joint2_deg: tuple[float, float]
    joint4_deg: tuple[float, float]
    z_mm: tuple[float, float]
    joint1_speed_deg_s: float
    joint2_speed_deg_s: float
    joint3_speed_mm_s: float
    joint4_speed_deg_s: float

    @property
    def reach_mm(self) -> float:
        return self.link1_mm + self.link2_mm


@dataclass(frozen=True)
class DeviceFacts:
    barrett: BarrettFacts
    adept: AdeptFacts
    cobra: CobraLimits


def _build(cls: type, table: dict[str, Any], section: str) -> Any:
    names = set(cls.__dataclass_fields__)
    missing = names - set(table)
    extra = set(table) - names
    if missing or extra:
        raise ConfigurationError(f"[{section}] in {FACTS_FILE}: missing {sorted(missing)}, unknown {sorted(extra)}")
    values = {}
    for name in names:
        value = table[name]
        if isinstance(value, list):
            value = tuple(value)
        if isinstance(value, dict):
            value = {int(k): v for k, v in value.items()}
        values[name] = value
    return cls(**values)


def load_facts(path: Path | None = None) -> DeviceFacts:
    """Read the facts file; ``path=None`` reads the one shipped in the package."""
    if path is None:
        text = resources.files("hardware").joinpath(FACTS_FILE).read_text(encoding="utf-8")
    else:
        text = Path(path).read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{FACTS_FILE} is not valid TOML: {exc}") from exc
    facts = DeviceFacts(
        barrett=_build(BarrettFacts, data.get("barrett", {}), "barrett"),
        adept=_build(AdeptFacts, data.get("adept", {}), "adept"),
        cobra=_build(CobraLimits, data.get("cobra_limits", {}), "cobra_limits"),
    )
    if facts.adept.byte_order not in ("little", "big"):
        raise ConfigurationError(f"[adept] byte_order must be 'little' or 'big', not {facts.adept.byte_order!r}")
    return facts
