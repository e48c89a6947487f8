"""Reading drive profiles from TOML, strictly: an unknown key or a bad value is a UsageError
that names the file and the key (docs/drive-profiles.md gives the format)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from ..errors import UsageError
from . import model

#: Where the shipped profiles live (package data).
PROFILE_DIR = Path(__file__).parent
_IDENTITY_KEYS = ("vendor_id", "product_code", "revision", "serial")


class _Section:
    """One TOML table being read: every key must be taken, and errors name file and key."""

    def __init__(self, where: str, table: Any, name: str):
        self.where, self.name = where, name
        if not isinstance(table, dict):
            self.fail(None, f"must be a table, got {table!r}")
        self.table = dict(table)
        self.taken: set[str] = set()

    def fail(self, key: str | None, message: str):
        at = f"[{self.name}]" + (f" {key}" if key else "")
        raise UsageError(f"drive profile {self.where}: {at}: {message}")

    def has(self, key: str) -> bool:
        return key in self.table

    def get(self, key: str, default: Any = ..., kind: type | tuple = object) -> Any:
        self.taken.add(key)
        if key not in self.table:
            if default is ...:
                self.fail(key, "missing")
            return default
        value = self.table[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
            self.fail(key, f"must be {names}, got {value!r}")
        return value

    def obj(self, key: str, default: Any = ...) -> model.ObjectRef | None:
        text = self.get(key, default, (str, type(None)) if default is None else str)
        return None if text is None else self.parse_ref(key, text)

    def parse_ref(self, key: str, text: Any) -> model.ObjectRef:
        if not isinstance(text, str):
            self.fail(key, f"an object is written \"0xINDEX\" or \"0xINDEX:SUB\", got {text!r}")
        head, _, sub = text.partition(":")
        try:
            if not head.lower().startswith("0x"):
                raise ValueError
            index = int(head, 16)
            subindex = int(sub, 16) if sub else 0
        except ValueError:
            self.fail(key, f"an object is written \"0xINDEX\" or \"0xINDEX:SUB\" (hex), got {text!r}")
        if not (0 <= index <= 0xFFFF and 0 <= subindex <= 0xFF):
            self.fail(key, f"object {text!r} out of range")
        return model.ObjectRef(index, subindex)

    def choice(self, key: str, choices: tuple, default: Any = ...) -> Any:
        value = self.get(key, default)
        if value not in choices:
            self.fail(key, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def positive(self, key: str, default: Any = ...) -> float | None:
        value = self.get(key, default, (float, type(None)) if default is None else float)
        if value is not None and not (math.isfinite(value) and value > 0):
            self.fail(key, f"must be a positive number, got {value!r}")
        return value

    def sub(self, key: str, default: Any = ...) -> _Section | None:
        table = self.get(key, default, (dict, type(None)) if default is None else dict)
        return None if table is None else _Section(self.where, table, f"{self.name}.{key}")

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.taken)
        if unknown:
            self.fail(unknown[0], f"unknown key (known: {', '.join(sorted(self.taken)) or 'none'})")


def shipped_profiles() -> tuple[str, ...]:
    """Names of the profiles shipped with the tool."""
    return tuple(sorted(p.stem for p in PROFILE_DIR.glob("*.toml")))


def load_profile(name_or_path: str | Path) -> model.DriveProfile:
    """A shipped profile by name (``"sim"``, ``"cia402"``, ...) or a TOML file by path.

    Raises
    ------
    UsageError
        No such profile or file, or the file is not a valid profile (the message names the
        file and the key).
    """
    text = str(name_or_path)
    path = Path(text)
    if path.suffix != ".toml" and "/" not in text and "\\" not in text:  # a shipped name
        path = PROFILE_DIR / f"{text}.toml"
        if not path.is_file():
            raise UsageError(f"no drive profile {text!r}: shipped are {', '.join(shipped_profiles())}, "
                             "or give a TOML file")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"drive profile {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"drive profile {path}: cannot read it: {e}") from e
    except tomllib.TOMLDecodeError as e:
        raise UsageError(f"drive profile {path}: not valid TOML: {e}") from e
    return parse_profile(data, path)


def find_profile(identity: dict[str, int]) -> model.DriveProfile | None:
    """The shipped profile whose ``match`` fits the 0x1018 ``identity`` (vendor_id,
    product_code, revision, serial), or None (the caller then uses ``cia402``)."""
    for name in shipped_profiles():
        profile = load_profile(name)
        if profile.matches(identity):
            return profile
    return None


def parse_profile(data: dict, path: Path) -> model.DriveProfile:
    """Build a :class:`~.model.DriveProfile` from parsed TOML ``data`` (``path`` names it in errors)."""
    where = str(path)
    top = _Section(where, data, "")
    top.name = "file"
    p = top.sub("profile")
    name = p.get("name", kind=str)
    title = p.get("title", kind=str)
    verified = p.get("hardware_verified", kind=bool)
    note = p.get("note", "", str)
    match = tuple(_match(p, m) for m in p.get("match", [], list))
    kt = p.positive("torque_constant_nm_per_a", None)
    eds = p.get("eds", None, (str, type(None)))
    p.done()

    c = top.sub("cycle")
    cycle_obj = c.obj("object", None)
    fixed_us = c.get("fixed_us", None, (int, type(None)))
    if cycle_obj is None:
        if fixed_us is None or fixed_us <= 0:
            c.fail("fixed_us", "a drive without a cycle object (object) needs its fixed cycle in us")
        kind = "fixed"
    elif fixed_us is not None and fixed_us <= 0:
        c.fail("fixed_us", f"must be a positive number of us, got {fixed_us}")
    elif cycle_obj.index not in (0x1006, 0x60C2):
        c.fail("object", f"the cycle is 0x1006 (us) or 0x60C2 (value, index), got {cycle_obj}")
    else:
        kind = "period_us" if cycle_obj.index == 0x1006 else "interpolation"
    exponent = c.get("index_exponent", -3, int)
    c.done()

    t = top.sub("torque")
    reference = t.choice("reference", ("rated_torque", "rated_current"))
    torque = model.TorqueSpec(
        target=t.obj("target"), actual=t.obj("actual"), max=t.obj("max", None),
        reference=reference,
        rated_torque=t.obj("rated_torque", "0x6076" if reference == "rated_torque" else None),
        rated_current=t.obj("rated_current") if reference == "rated_current" else t.obj("rated_current", None),
        offset=t.obj("offset", None),
        fine_target=_fine(t, "fine_target"), fine_actual=_fine(t, "fine_actual"))
    t.done()
    v = top.sub("velocity")
    velocity = _velocity(v)
    v.done()
    x = top.sub("position")
    position = _position(x)
    x.done()

    pdo = top.sub("pdo", None)
    rpdo = tpdo = ()
    if pdo is not None:
        rpdo = tuple(_pdo(pdo, "rpdo", m) for m in pdo.get("rpdo", [], list))
        tpdo = tuple(_pdo(pdo, "tpdo", m) for m in pdo.get("tpdo", [], list))
        pdo.done()

    hb = top.sub("heartbeat", None)
    heartbeat = None
    if hb is not None:
        heartbeat = hb.obj("object")
        hb.done()
    st = top.sub("store", None)
    store = None
    if st is not None:
        signature = st.get("signature", kind=str)
        if len(signature) != 4 or not signature.isascii():
            st.fail("signature", f"must be four ASCII characters, got {signature!r}")
        store = model.StoreSpec(st.obj("object"), signature)
        st.done()
    em = top.sub("emcy", None)
    trips: dict[int, str] = {}
    if em is not None:
        for key, text in em.get("trips", {}, dict).items():
            if not (key.isdigit() and 0 <= int(key) <= 255 and isinstance(text, str)):
                em.fail("trips", f"each trip is BYTE = \"name\" (0..255), got {key} = {text!r}")
            trips[int(key)] = text
        em.done()

    vl = top.sub("velocity_loop", None)
    loop = None
    if vl is not None:
        loop = _velocity_loop(vl)
        vl.done()
    filters = tuple(_filter(top, i, f) for i, f in enumerate(top.get("filters", [], list)))
    top.done()
    return model.DriveProfile(
        name=name, title=title, hardware_verified=verified, note=note, match=match,
        cycle=model.CycleSpec(cycle_obj, kind, exponent, fixed_us), torque=torque, velocity=velocity,
        position=position, rpdo=rpdo, tpdo=tpdo, heartbeat=heartbeat, store=store,
        emcy_trips=trips, velocity_loop=loop, filters=filters, torque_constant_nm_per_a=kt,
        eds=(path.parent / eds) if eds else None, path=path)


def _match(p: _Section, m: Any) -> dict[str, int]:
    s = _Section(p.where, m, "profile.match")
    out = {k: s.get(k, None, (int, type(None))) for k in _IDENTITY_KEYS}
    s.done()
    out = {k: v for k, v in out.items() if v is not None}
    if not out:
        s.fail(None, "a match entry names at least one of " + ", ".join(_IDENTITY_KEYS))
    return out


def _fine(t: _Section, key: str) -> model.FineTorque | None:
    s = t.sub(key, None)
    if s is None:
        return None
    out = model.FineTorque(s.obj("object"), s.positive("scale_nm"))
    s.done()
    return out


def _unit(sec: _Section, named: tuple[str, ...], scale_key: str) -> tuple[str, float | None]:
    """A section's ``unit``: one of the ``named`` units, or ``{ <scale_key> = x }`` (then
    ``("scale", x)``)."""
    unit = sec.get("unit", kind=(str, dict))
    if isinstance(unit, dict):
        s = _Section(sec.where, unit, f"{sec.name}.unit")
        scale = s.positive(scale_key)
        s.done()
        return "scale", scale
    if unit not in named:
        choices = ", ".join(f'"{n}"' for n in named)
        sec.fail("unit", f"must be {choices} or {{ {scale_key} = ... }}, got {unit!r}")
    return unit, None


def _velocity(v: _Section) -> model.VelocitySpec:
    unit, scale = _unit(v, ("rpm", "si_unit", "increments_per_s"), "scale_rad_s")
    return model.VelocitySpec(actual=v.obj("actual"), target=v.obj("target", None), max=v.obj("max", None),
                        unit=unit, scale_rad_s=scale, si_unit=v.obj("si_unit", "0x60A9"),
                        max_unit=v.choice("max_unit", ("rpm", "velocity"), "rpm"))


def _position(x: _Section) -> model.PositionSpec:
    unit, scale = _unit(x, ("increments",), "scale_rad")
    per_rev = x.get("increments_per_rev", None, (int, type(None)))
    if per_rev is not None and per_rev <= 0:
        x.fail("increments_per_rev", f"must be a positive integer, got {per_rev!r}")
    return model.PositionSpec(actual=x.obj("actual"), limits=x.obj("limits", None), unit=unit,
                        scale_rad=scale, increments_per_rev=per_rev,
                        encoder=x.obj("encoder", "0x608F" if unit == "increments" else None))


def _pdo(pdo: _Section, kind: str, m: Any) -> model.PdoMap:
    s = _Section(pdo.where, m, f"pdo.{kind}")
    number = s.get("number", kind=int)
    if not 1 <= number <= 512:
        s.fail("number", f"a PDO number is 1..512, got {number}")
    entries = s.get("map", kind=list)
    if not entries:
        s.fail("map", "maps at least one object")
    out = model.PdoMap(number, tuple(s.parse_ref("map", e) for e in entries))
    s.done()
    return out


def _gain(vl: _Section, key: str, units: tuple[str, ...]) -> model.Gain | None:
    s = vl.sub(key, None)
    if s is None:
        return None
    out = model.Gain(s.obj("object"), s.choice("unit", units), s.positive("scale", 1.0),
               s.get("integer", False, bool))
    s.done()
    return out


def _velocity_loop(vl: _Section) -> model.VelocityLoopSpec:
    kp = _gain(vl, "kp", model.KP_UNITS)
    if kp is None:
        vl.fail("kp", "missing")
    ti, ki = _gain(vl, "ti", model.TI_UNITS), _gain(vl, "ki", model.KI_UNITS)
    if (ti is None) == (ki is None):
        vl.fail("ti", "give exactly one of ti (the drive takes an integral time) or ki (a gain)")
    return model.VelocityLoopSpec(kp, ti, ki)


def _filter(top: _Section, i: int, f: Any) -> model.FilterSlot:
    s = _Section(top.where, f, f"filters {i + 1}")
    name = s.get("name", kind=str)
    s.name = f"filters {name!r}"
    where = s.choice("where", model.FILTER_PLACES)
    form = s.choice("form", model.FILTER_FORMS)
    fields = model.FORM_FIELDS[form]
    o = s.sub("objects")
    objects = {k: o.obj(k) for k in fields}
    o.done()
    off_s = s.sub("off", None)
    off: dict[str, float] = {}
    if off_s is not None:
        off = {k: off_s.get(k, kind=float) for k in fields}
        off_s.done()
    elif form == "coefficients":
        off = dict(zip(fields, (1.0, 0.0, 0.0, 0.0, 0.0)))
    type_obj = s.obj("type", None)
    type_on = s.get("type_on", None, (int, type(None)))
    type_off = s.get("type_off", None, (int, type(None)))
    if type_obj is not None and (type_on is None or type_off is None):
        s.fail("type", "a type object needs type_on and type_off")
    if not off and type_obj is None:
        s.fail("off", f"a {form} slot needs the values of an empty slot (off) or a type object")
    sign = s.get("denominator_sign", 1, int)
    if sign not in (1, -1):
        s.fail("denominator_sign", f"must be 1 or -1, got {sign}")
    order = s.get("order", 2, int)
    if order not in (1, 2):
        s.fail("order", f"must be 1 or 2, got {order}")
    out = model.FilterSlot(name=name, where=where, form=form, objects=objects, off=off, type=type_obj,
                     type_on=type_on, type_off=type_off, denominator_sign=sign,
                     discretization=s.choice("discretization", model.DISCRETIZATIONS, "tustin_prewarp_fz"),
                     min_hz=s.positive("min_hz", None), max_hz=s.positive("max_hz", None),
                     order=order)
    s.done()
    return out
