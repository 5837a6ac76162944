"""Scenario: the typed, frozen, validated configuration of SPEC section 11
(``docs/model.md`` §11, the system model with the section numbers the code cites).

Every parameter of the system model is a field of :class:`Scenario` with its unit,
its SPEC section and, where the paper is silent, the **[decision]** it fills. Named,
versioned presets (``calibrated-v1``, the default, and ``paper-v1``) are built from
the field defaults plus a few overrides; a change of semantics bumps the version.

Scenario files are flat TOML tables of ``key = value`` with the field names below, an
optional ``base = "<preset>"`` naming the preset they start from (default
``calibrated-v1``). :func:`dump_scenario` writes such a file and
:func:`load_scenario` reads it back to an identical :class:`Scenario`.

Most of this module's 450 lines are the parameter table itself: one documented
field per parameter, with unit, range and SPEC section.
"""

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "DEFAULT_SCENARIO",
    "PRESETS",
    "Scenario",
    "ScenarioError",
    "dump_scenario",
    "load_scenario",
    "parameter_table",
]

DEFAULT_SCENARIO = "calibrated-v1"


class ScenarioError(ValueError):
    """A scenario parameter is unknown, of the wrong type, or out of range."""


def _p(
    default: Any,
    unit: str,
    doc: str,
    spec: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[str, ...] | None = None,
    decision: str | None = None,
) -> Any:
    """A dataclass field carrying unit, documentation and the allowed range."""
    meta = dict(
        unit=unit,
        doc=doc,
        spec=spec,
        lo=lo,
        hi=hi,
        lo_open=lo_open,
        hi_open=hi_open,
        choices=choices,
        decision=decision,
    )
    return field(default=default, metadata=meta)


# Every number has a finite range: wide enough for any physical reading of the
# model (the presets' values lie well inside), narrow enough that no product of
# parameters overflows and no slot length or distance is below what the model can
# resolve (docs/parameters.md lists them).
POS = dict(lo=0.0, lo_open=True)  # strictly positive
UNIT = dict(lo=0.0, hi=1.0)
WEIGHT = dict(lo=0.0, hi=1000.0)  # cost weights and penalties


@dataclass(frozen=True)
class Scenario:
    """All parameters of the system model (SPEC section 11), SI units.

    Build one with :func:`load_scenario`; constructing directly also validates.
    Field metadata (``dataclasses.fields(Scenario)``) holds unit, SPEC section,
    allowed range and the **[decision]** each parameter fills.
    """

    name: str = _p("custom", "-", "Scenario name (preset name or 'custom').", "§11")
    # --- entities and time (SPEC §1) ---------------------------------------------
    n_uav: int = _p(3, "-", "Number of UAVs N (agents).", "§1", lo=1, hi=64)
    n_mt: int = _p(10, "-", "Number of mobile terminals M.", "§1", lo=1, hi=1024)
    area_side: float = _p(1000.0, "m", "Side L of the square area.", "§1", lo=10.0, hi=1e5)
    horizon: int = _p(200, "slot", "Number of slots T of an episode.", "§1", lo=1, hi=1_000_000)
    dt: float = _p(1.0, "s", "Slot length.", "§1", lo=1e-3, hi=3600.0)
    # --- UAV mobility (SPEC §2) --------------------------------------------------
    z_min: float = _p(60.0, "m", "Lowest UAV altitude.", "§2", lo=1.0, hi=1e4)
    z_max: float = _p(120.0, "m", "Highest UAV altitude.", "§2", lo=1.0, hi=1e4)
    v_max: float = _p(50.0, "m/s", "Largest UAV speed.", "§2", lo=0.1, hi=500.0)
    d_min: float = _p(10.0, "m", "Minimum UAV separation.", "§2", lo=0.0, hi=1e4)
    # --- MT mobility: Gauss-Markov (SPEC §2) -------------------------------------
    gm_alpha: float = _p(0.8, "-", "Gauss-Markov memory α.", "§2", **UNIT, decision="α = 0.8")
    mt_speed_mean: float = _p(
        2.0, "m/s", "Mean MT speed v̄.", "§2", lo=0.0, hi=100.0, decision="v̄ = 2 m/s"
    )
    mt_speed_std: float = _p(
        0.5, "m/s", "MT speed spread σ_v.", "§2", lo=0.0, hi=100.0, decision="σ_v = 0.5 m/s"
    )
    mt_heading_std: float = _p(
        0.3, "rad", "MT heading spread σ_θ.", "§2", lo=0.0, hi=10.0, decision="σ_θ = 0.3 rad"
    )
    reflect_mean_heading: bool = _p(
        True,
        "-",
        "At a wall, mirror the MT's mean heading θ̄_m together with its heading.",
        "§2",
        decision="SPEC mirrors 'the angle'; mirroring θ̄_m too keeps the MT from "
        "being pulled straight back into the wall",
    )
    # --- coverage (SPEC §3) ------------------------------------------------------
    r_u2m: float = _p(500.0, "m", "UAV-to-MT coverage radius R_U2M.", "§3", lo=1.0, hi=1e6)
    r_u2u: float = _p(500.0, "m", "UAV-to-UAV link range R_U2U.", "§3", lo=1.0, hi=1e6)
    # --- channels (SPEC §4) ------------------------------------------------------
    carrier_freq: float = _p(2e9, "Hz", "Carrier frequency f_c.", "§4", lo=1e6, hi=1e12)
    path_loss_exp: float = _p(2.3, "-", "Path-loss exponent λ.", "§4", lo=1.0, hi=10.0)
    d_ref: float = _p(
        1.0,
        "m",
        "Reference distance of the free-space loss: FS is taken at max(d, d_ref).",
        "§4",
        lo=1e-3,
        hi=100.0,
        decision="the free-space law holds in the far field only; closer than d_ref "
        "(two UAVs at one point: a collision) the loss keeps its value at d_ref, so every "
        "gain is finite",
    )
    los_a: float = _p(
        9.61, "-", "LoS model parameter κ0 (urban a).", "§4", lo=0.0, hi=100.0, lo_open=True
    )
    los_b: float = _p(
        0.16, "-", "LoS model parameter κ1 (urban b).", "§4", lo=0.0, hi=10.0, lo_open=True
    )
    eta_los: float = _p(1.0, "-|dB", "Excess path loss η_LoS.", "§4", lo=0.0, hi=200.0)
    eta_nlos: float = _p(20.0, "-|dB", "Excess path loss η_NLoS.", "§4", lo=0.0, hi=200.0)
    eta_unit: str = _p(
        "linear",
        "-",
        "How η_LoS, η_NLoS are read: 'linear' multipliers or 'db'.",
        "§4",
        choices=("linear", "db"),
        decision="printed values as linear multipliers; the source's dB reading is this option",
    )
    p_mt: float = _p(0.1, "W", "MT transmit power p_m.", "§4", lo=0.0, hi=100.0, lo_open=True)
    p_uav: float = _p(
        0.5, "W", "UAV transmit power p_n (A2A).", "§4", lo=0.0, hi=100.0, lo_open=True
    )
    interference: str = _p(
        "orthogonal",
        "-",
        "'coverage' (paper's sums) or 'orthogonal' (I = 0).",
        "§4",
        choices=("coverage", "orthogonal"),
        decision="coverage sum excludes the receiver n' itself",
    )
    noise: str = _p(
        "psd",
        "-",
        "'power' (σ² = noise_dbm) or 'psd' (σ² = N0 · pool bandwidth).",
        "§4",
        choices=("power", "psd"),
    )
    noise_dbm: float = _p(
        -174.0, "dBm", "Noise power σ² for noise = 'power'.", "§4", lo=-300, hi=100
    )
    noise_dbm_per_hz: float = _p(
        -174.0, "dBm/Hz", "Noise PSD N0 for noise = 'psd'.", "§4", lo=-300, hi=100
    )
    bw_uav: float = _p(20e6, "Hz", "Uplink bandwidth pool W_n per UAV.", "§6", lo=1e3, hi=1e11)
    bw_a2a: float = _p(
        10e6,
        "Hz",
        "A2A migration bandwidth pool W^A_n per (source) UAV.",
        "§6",
        lo=1e3,
        hi=1e11,
        decision="W^A_n = 10 MHz, per migrated task out of the source UAV's pool",
    )
    # --- semantics (SPEC §5, §7) -------------------------------------------------
    abg_g1: float = _p(
        0.92, "-", "ABG similarity parameter g1 (ceiling).", "§5", lo=0.0, hi=1.0, lo_open=True
    )
    abg_g2: float = _p(2.08, "-", "ABG similarity parameter g2.", "§5", lo=0.0, hi=100.0)
    abg_g3: float = _p(
        7.28, "-", "ABG similarity parameter g3.", "§5", lo=0.0, hi=1e4, lo_open=True
    )
    abg_g4: float = _p(
        0.97, "-", "ABG similarity parameter g4.", "§5", lo=0.0, hi=100.0, lo_open=True
    )
    similarity_clip: bool = _p(
        True,
        "-",
        "Clip δ_{n,m} into [0, g1].",
        "§5",
        decision="clip at 0: the ABG curve is negative for r < ~0.17",
    )
    rho_sem: float = _p(
        0.2,
        "-",
        "Semantic compression ratio: feature bits b̂ = ρ_sem · u.",
        "§7",
        lo=0.0,
        hi=1.0,
        lo_open=True,
        decision="ρ_sem = 0.2",
    )
    recon_ratio: float = _p(
        1.0,
        "-",
        "Reconstructed task size û = recon_ratio · u.",
        "§7",
        lo=0.0,
        hi=10.0,
        lo_open=True,
        decision="û = u",
    )
    # --- computing (SPEC §7-8) ---------------------------------------------------
    f_mt: float = _p(1e9, "cycles/s", "MT CPU frequency f_m.", "§7", lo=1e6, hi=1e14)
    f_uav: float = _p(5e9, "cycles/s", "UAV CPU frequency f_n.", "§7", lo=1e6, hi=1e14)
    kappa: float = _p(
        1e-28, "J·s²/cycle³", "Effective switched capacitance κ.", "§8", lo=0.0, hi=1e-20
    )
    c_com: float = _p(
        1000.0, "cycles/bit", "Computing intensity C_com.", "§7", lo=0.0, hi=1e6, lo_open=True
    )
    c_enc: float = _p(500.0, "cycles/bit", "Encoding intensity C_enc.", "§7", lo=0.0, hi=1e6)
    c_dec: float = _p(200.0, "cycles/bit", "Decoding intensity C_dec.", "§7", lo=0.0, hi=1e6)
    task_bits_min: float = _p(
        2e6,
        "bit",
        "Smallest task size (u ~ Uniform).",
        "§1",
        lo=1.0,
        hi=1e10,
        decision="u ~ Uniform[2, 6] Mbit",
    )
    task_bits_max: float = _p(6e6, "bit", "Largest task size.", "§1", lo=1.0, hi=1e10)
    # --- propulsion (SPEC §8, Zeng-Xu-Zhang 2019) -------------------------------
    p0: float = _p(79.86, "W", "Blade profile power P0.", "§8", lo=0.0, hi=1e4)
    p1: float = _p(88.63, "W", "Induced power P1.", "§8", lo=0.0, hi=1e4)
    u_tip: float = _p(120.0, "m/s", "Rotor tip speed U_tip.", "§8", lo=1.0, hi=1000.0)
    v0: float = _p(4.03, "m/s", "Mean rotor induced velocity v0.", "§8", lo=0.1, hi=100.0)
    d0: float = _p(
        0.6,
        "-",
        "Fuselage drag ratio d0.",
        "§8",
        lo=0.0,
        hi=10.0,
        decision="d0 = 0.6 (missing from the paper's table; Zeng et al. 2019)",
    )
    air_density: float = _p(1.225, "kg/m³", "Air density ρ.", "§8", lo=0.0, hi=10.0)
    rotor_solidity: float = _p(0.05, "-", "Rotor solidity s.", "§8", **UNIT)
    rotor_area: float = _p(0.503, "m²", "Rotor disc area A.", "§8", lo=0.0, hi=100.0)
    e_batt: float = _p(5e5, "J", "Battery energy per UAV E_batt.", "§8", lo=1.0, hi=1e10)
    # --- cost and penalties (SPEC §9) --------------------------------------------
    w_latency: float = _p(1 / 3, "-", "Cost weight ω_L.", "§9", **WEIGHT)
    w_energy: float = _p(1 / 3, "-", "Cost weight ω_E.", "§9", **WEIGHT)
    w_similarity: float = _p(1 / 3, "-", "Cost weight ω_δ.", "§9", **WEIGHT)
    delta_th: float = _p(0.8, "-", "Similarity threshold δ_th.", "§9", **UNIT)
    pen_collision: float = _p(0.5, "-", "Penalty ϑ1 per too-close pair.", "§9", **WEIGHT)
    pen_boundary: float = _p(0.5, "-", "Penalty ϑ2 per UAV leaving the box.", "§9", **WEIGHT)
    pen_battery: float = _p(1.0, "-", "Penalty ϑ3 per depleted UAV.", "§9", **WEIGHT)
    pen_semantic: float = _p(2.0, "-", "Penalty ϑ4 when δ(t) < δ_th.", "§9", **WEIGHT)

    def __post_init__(self) -> None:
        _validate(self)

    def replace(self, **overrides: Any) -> "Scenario":
        """A copy with some parameters changed (validated like a file)."""
        return _build({**self.to_dict(), **overrides})

    def to_dict(self) -> dict[str, Any]:
        """All parameters as a plain ``{name: value}`` dict."""
        return dataclasses.asdict(self)


# ----------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------

FIELDS = {f.name: f for f in dataclasses.fields(Scenario)}


def _num(x: float) -> str:
    """A bound as written in messages and docs: ``1000``, ``0.001``, ``1e+11``."""
    if isinstance(x, int):
        return str(x)
    short = f"{x:g}"
    return short if float(short) == x else repr(x)


def _describe(f: dataclasses.Field) -> str:
    """What a field allows, as the messages and docs/parameters.md write it."""
    m = f.metadata
    if m["choices"]:
        return "one of " + ", ".join(repr(c) for c in m["choices"])
    if f.type is bool:
        return "true or false"
    if f.type is str:
        return "a string"
    kind = "an integer" if f.type is int else "a number"
    lo, hi = m["lo"], m["hi"]
    if lo is None and hi is None:
        return kind
    left = "-inf" if lo is None else _num(lo)
    right = "inf" if hi is None else _num(hi)
    lb = "(" if (lo is None or m["lo_open"]) else "["
    rb = ")" if (hi is None or m["hi_open"]) else "]"
    return f"{kind} in {lb}{left}, {right}{rb}"


def _check_field(f: dataclasses.Field, value: Any) -> Any:
    """Type-check and range-check one value; return it coerced (int -> float)."""
    m = f.metadata
    where = f"scenario parameter {f.name!r}"
    if f.type is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} must be true or false, got {value!r}")
        return value
    if f.type is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where} must be a string, got {value!r}")
        if m["choices"] and value not in m["choices"]:
            raise ScenarioError(f"{where} must be {_describe(f)}, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where} must be {_describe(f)}, got {value!r}")
    if f.type is int:
        if not isinstance(value, int):
            raise ScenarioError(f"{where} must be an integer, got {value!r}")
    else:
        try:
            value = float(value)
        except OverflowError:  # an integer beyond any float
            raise ScenarioError(
                f"{where} must be {_describe(f)}, got an integer of {len(str(value))} digits"
            ) from None
        if not math.isfinite(value):
            raise ScenarioError(f"{where} must be {_describe(f)}, got {value!r}")
    lo, hi = m["lo"], m["hi"]
    bad_lo = lo is not None and (value <= lo if m["lo_open"] else value < lo)
    bad_hi = hi is not None and (value >= hi if m["hi_open"] else value > hi)
    if bad_lo or bad_hi:
        raise ScenarioError(f"{where} must be {_describe(f)}, got {value!r}")
    return value


def _validate(sc: Scenario) -> None:
    for f in FIELDS.values():
        value = _check_field(f, getattr(sc, f.name))
        object.__setattr__(sc, f.name, value)  # coerce ints given for floats
    pairs = [
        ("z_min", "z_max", "z_min must be below z_max"),
        ("task_bits_min", "task_bits_max", "task_bits_min must not exceed task_bits_max"),
    ]
    for lo, hi, msg in pairs:
        if getattr(sc, lo) > getattr(sc, hi) or (lo == "z_min" and sc.z_min == sc.z_max):
            raise ScenarioError(
                f"scenario parameters {lo!r}={getattr(sc, lo)!r} and "
                f"{hi!r}={getattr(sc, hi)!r}: {msg}"
            )
    # UAVs are placed uniformly at random until pairwise distance >= d_min; refuse
    # scenarios where that rejection sampling would (practically) never end.
    box = sc.area_side**2 * (sc.z_max - sc.z_min)
    ball = 4 / 3 * math.pi * sc.d_min**3
    if sc.n_uav > 1 and sc.n_uav * (sc.n_uav - 1) / 2 * ball > 0.5 * box:
        raise ScenarioError(
            f"scenario parameter 'd_min'={sc.d_min!r} is too large to place "
            f"n_uav={sc.n_uav} UAVs at random in the area; lower d_min or n_uav"
        )


def _build(values: dict[str, Any]) -> Scenario:
    unknown = sorted(set(values) - set(FIELDS))
    if unknown:
        raise ScenarioError(
            f"unknown scenario parameter(s) {', '.join(map(repr, unknown))}; "
            f"allowed: {', '.join(FIELDS)} (see docs/parameters.md)"
        )
    for k, v in values.items():
        values[k] = _check_field(FIELDS[k], v)
    return Scenario(**values)


# ----------------------------------------------------------------------------------
# presets
# ----------------------------------------------------------------------------------

#: Named, versioned presets (SPEC §11) as overrides of the field defaults.
PRESETS: dict[str, dict[str, Any]] = {
    # Orthogonal bands and a noise PSD over the pool bandwidth: the default.
    "calibrated-v1": {"interference": "orthogonal", "noise": "psd"},
    # The paper's equations exactly as printed.
    "paper-v1": {"interference": "coverage", "noise": "power"},
}


def _read_file(path: Path, key: str) -> dict[str, Any]:
    """The parameters of the TOML scenario file ``path`` (``key`` as the user wrote
    it), on its base preset, each checked; every failure is one ScenarioError that
    names the file."""
    where = f"scenario file {key!r}"
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ScenarioError(f"{where} does not exist") from None
    except IsADirectoryError:
        raise ScenarioError(f"{where} is a folder, not a TOML file") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            f"{where} is not UTF-8 text (byte {exc.start}); a scenario file is TOML text "
            "(uavopt scenario dump writes one)"
        ) from None
    except OSError as exc:
        raise ScenarioError(f"{where} cannot be read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where} is not valid TOML: {exc}") from None
    base = data.pop("base", DEFAULT_SCENARIO)
    if not isinstance(base, str) or base not in PRESETS:
        raise ScenarioError(
            f"{where}: 'base' must be one of {', '.join(map(repr, PRESETS))}, got {base!r}"
        )
    nested = [k for k, v in data.items() if isinstance(v, dict)]
    if nested:
        raise ScenarioError(
            f"{where}: tables are not allowed ({', '.join(nested)}); write flat 'key = value' lines"
        )
    values = {"name": "custom", **PRESETS[base], **data}
    try:  # the file's own values, before any override, so that errors name the file
        _build(dict(values))
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    return values


def load_scenario(name_or_path: str | Path = DEFAULT_SCENARIO, **overrides: Any) -> Scenario:
    """Load a preset by name or a TOML scenario file, then apply ``overrides``.

    Args:
        name_or_path: a preset name (``"calibrated-v1"``, ``"paper-v1"``) or the path
            of a TOML file of ``key = value`` pairs (optionally ``base = "<preset>"``).
            A file whose ``name`` is a preset's but whose values differ from that
            preset's is named ``<preset>+custom``, as ``overrides`` are.
        **overrides: parameter values by their documented names, e.g. ``n_mt=14``.

    Raises:
        ScenarioError: unknown preset or key, wrong type or out-of-range value; the
            message names the key and what is allowed.
    """
    key = str(name_or_path)
    if key in PRESETS:
        values: dict[str, Any] = {"name": key, **PRESETS[key]}
    else:
        path = Path(key)
        if not key.strip() or (not path.suffix == ".toml" and not path.exists()):
            raise ScenarioError(
                f"unknown scenario {key!r}: not a preset "
                f"({', '.join(PRESETS)}) and no such TOML file"
            )
        values = _read_file(path, key)
        named = values["name"]
        if named in PRESETS and not overrides:
            # a file that names a preset (a dump edited by hand) but differs from it
            # is not that preset: label it as --set does, so results never share its
            # name
            built, preset = (
                _build(dict(values)).to_dict(),
                _build({"name": named, **PRESETS[named]}),
            )
            if built != preset.to_dict():
                values["name"] = named + "+custom"
    if overrides:
        values.update(overrides)
        if "name" not in overrides and values["name"] in PRESETS:
            values["name"] = values["name"] + "+custom"
    return _build(values)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(value)  # int, or a float repr that round-trips exactly


def dump_scenario(sc: Scenario) -> str:
    """The scenario as an editable TOML file that :func:`load_scenario` reads back
    to an identical :class:`Scenario` (every parameter written, with its unit)."""
    lines = [
        "# uavopt scenario file: every parameter of the system model (docs/model.md §11,",
        "# docs/parameters.md), SI units.",
        "# Edit values and load with uavopt.load_scenario('this.toml').",
    ]
    for f in FIELDS.values():
        m = f.metadata
        lines.append(f"# {m['doc']} [{m['unit']}] ({_describe(f)})")
        lines.append(f"{f.name} = {_toml_value(getattr(sc, f.name))}")
    return "\n".join(lines) + "\n"


def parameter_table() -> str:
    """A Markdown table of every parameter: name, unit, defaults, SPEC section and
    the **[decision]** it fills (the source of ``docs/parameters.md``)."""
    presets = {name: load_scenario(name) for name in PRESETS}
    head = "| name | unit | " + " | ".join(presets) + " | allowed | SPEC | meaning |"
    rows = [head, "|" + "---|" * (5 + len(presets))]
    for f in FIELDS.values():
        m = f.metadata
        vals = " | ".join(f"`{_toml_value(getattr(p, f.name))}`" for p in presets.values())
        meaning = m["doc"]
        if m["decision"]:
            meaning += f" **[decision]** {m['decision']}."
        rows.append(
            f"| `{f.name}` | {m['unit']} | {vals} | {_describe(f)} | {m['spec']} | {meaning} |"
        )
    return "\n".join(rows) + "\n"
