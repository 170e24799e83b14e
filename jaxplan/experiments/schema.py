"""Experiment configs: a TOML file per analysis, validated with pydantic, expanded into cases.

A config names its ``kind`` (a module of :mod:`jaxplan.experiments.kinds`) and
its parameters; every parameter whose value is a list is swept (the grid is
the product of all lists, in the order the keys are written)::

    name = "fig7-mapping"
    kind = "mapping"
    surface = ["semi-ellipsoid", "cosine", "origami"]
    pattern = ["zigzag", "spiral", "knot"]
    method = ["conformal", "projection"]
    stp = "auto"

    [paper]            # the paper's reference figures, printed beside ours in table.md
    ...

Values that go together (a surface and the paper's density for it) are ``[[variant]]`` tables:
the grid is every variant times the product of the lists (a key is set either in the variants or at
the top, not both)::

    [[variant]]
    surface = "semi-ellipsoid"
    density = 150.0
    [[variant]]
    surface = "cosine"
    density = 1100.0

Top-level keys: ``name``, ``kind``, ``description``, ``batch`` (cases per
batched call / Ray task), ``paper`` (the kind's :class:`PaperRef` model), ``variant``;
every other key is a parameter of the kind (its ``Params`` model, whose
fields are scalars; a field marked ``fixed`` cannot be swept). Every
problem is one :class:`~jaxplan.errors.JaxplanError` line that names the file and
the key. Lengths in mm.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import JaxplanError

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

#: Keys of a config that are not parameters of its kind.
TOP_KEYS = ("name", "kind", "description", "batch", "paper", "variant")


class CaseParams(BaseModel):
    """Base of every kind's parameters: one case of a grid (scalars only, unknown keys refused, strict types:
    ``density = "5"`` is an error, not 5.0)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    seed: int = Field(0, description="random seed of everything the case samples")


class PaperRef(BaseModel):
    """Base of a kind's reference figures (the ``[paper]`` table); ``why`` explains where ours differ."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: str = Field("", description="where in the paper the figures are (e.g. 'Table 1')")
    why: str = Field("", description="one sentence: where our figures differ from the paper's and why")


def known_surface(name: str) -> str:
    """``name`` if it is a built-in surface (:data:`jaxplan.surfaces.SURFACES`); else the ValueError a kind's
    ``surface`` validator raises (the runner turns it into one line naming the key)."""
    from .. import surfaces

    if name not in surfaces.SURFACES:
        raise ValueError(f"unknown surface {name!r}; choose one of: {', '.join(sorted(surfaces.SURFACES))}")
    return name


def fixed(default: Any, description: str = "", **kw) -> Any:
    """A parameter that cannot be swept (a list given for it is an error)."""
    return Field(default, description=description, json_schema_extra={"fixed": True}, **kw)


def _is_fixed(model: type[BaseModel], key: str) -> bool:
    extra = model.model_fields[key].json_schema_extra
    return isinstance(extra, dict) and bool(extra.get("fixed"))


def _one_line(exc: ValidationError, where: str, prefix: tuple = ()) -> JaxplanError:
    err = exc.errors()[0]
    loc = ".".join(str(x) for x in (*prefix, *err["loc"])) or "?"
    if err["type"] == "extra_forbidden":
        return JaxplanError(f"{where}: unknown key {loc!r}")
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    got = err.get("input")
    shown = json.dumps(got, default=str) if got is not None and not isinstance(got, dict) else None
    return JaxplanError(f"{where}: key {loc!r}: {msg}" + (f" (got {shown})" if shown else ""))


@dataclass(frozen=True)
class Case:
    """One point of a grid: its parameters (the kind's ``Params``), its hash and its place in the grid."""

    index: int
    params: CaseParams
    hash: str

    def as_dict(self) -> dict:
        return self.params.model_dump(mode="json")


def case_hash(kind: str, params: dict) -> str:
    """A stable key of a case: sha256 of its kind and its full parameters (defaults included), 16 hex digits.

    The config's name is not part of it, so two configs share rows only if they write to one folder.
    """
    blob = json.dumps({"kind": kind, "params": params}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass(frozen=True)
class ExperimentConfig:
    """A validated config: its kind module, its cases and reference figures."""

    name: str
    kind: str
    description: str
    batch: int
    paper: PaperRef
    grid: dict[str, list]
    cases: tuple[Case, ...]
    source: str

    @property
    def module(self):
        from .kinds import get_kind

        return get_kind(self.kind)

    def swept(self) -> list[str]:
        """The parameters that take more than one value in the grid."""
        return [k for k, v in self.grid.items() if len(v) > 1]


def _top_grid(raw: dict, Params, kind: str, where: str) -> dict[str, list]:
    """The parameters set at the top of a config: ``key -> values`` (one value, or the list it sweeps)."""
    grid: dict[str, list] = {}
    for key, value in raw.items():
        if key in TOP_KEYS:
            continue
        if key not in Params.model_fields:
            known = ", ".join(k for k in Params.model_fields)
            raise JaxplanError(f"{where}: unknown key {key!r} for kind {kind!r}; its keys: {known}")
        if isinstance(value, dict):
            raise JaxplanError(f"{where}: key {key!r}: a table where a value (or a list of values) belongs")
        if isinstance(value, list):
            if _is_fixed(Params, key):
                raise JaxplanError(f"{where}: key {key!r}: a list where one value belongs (it cannot be swept)")
            if not value:
                raise JaxplanError(f"{where}: key {key!r}: an empty list sweeps nothing")
            if any(isinstance(v, (list, dict)) for v in value):
                raise JaxplanError(f"{where}: key {key!r}: a list inside the list of values to sweep")
            if len({json.dumps(v, sort_keys=True) for v in value}) != len(value):
                raise JaxplanError(f"{where}: key {key!r}: the values to sweep repeat")
            grid[key] = list(value)
        else:
            grid[key] = [value]
    return grid


def _variants(raw: dict, Params, kind: str, grid: dict[str, list], where: str) -> list[dict]:
    """The config's ``[[variant]]`` tables, checked; each key they set joins ``grid`` with the values the
    variants give it (None: a variant that leaves it at its default)."""
    variants = raw.get("variant", [{}])
    if not isinstance(variants, list) or not variants or not all(isinstance(v, dict) for v in variants):
        raise JaxplanError(f"{where}: key 'variant': must be one or more [[variant]] tables of parameters")
    for j, v in enumerate(variants):
        for key, value in v.items():
            vk = f"variant[{j}].{key}"
            if key not in Params.model_fields:
                raise JaxplanError(f"{where}: unknown key {vk!r} for kind {kind!r}")
            if key in grid:
                raise JaxplanError(f"{where}: key {vk!r} is also set at the top; set it in one place")
            if isinstance(value, (list, dict)):
                raise JaxplanError(f"{where}: key {vk!r}: a {'list' if isinstance(value, list) else 'table'} "
                                   "where one value belongs")
    for key in dict.fromkeys(k for v in variants for k in v):  # first-appearance order (a set's order varies
        # with the process's string hashing: the report's "swept" line came out in another order each run)
        grid[key] = []
        for v in variants:  # None: a variant that leaves the key at its default
            if v.get(key) not in grid[key]:
                grid[key].append(v.get(key))
    return variants


def parse_config(raw: dict, where: str) -> ExperimentConfig:
    """Validate a config table (already read from TOML) and expand its grid; ``where`` names it in errors."""
    from .kinds import KINDS, get_kind

    if not isinstance(raw, dict):
        raise JaxplanError(f"{where}: a config must be a table of keys")
    name = raw.get("name")
    if not isinstance(name, str) or not name.strip():
        raise JaxplanError(f"{where}: key 'name': must be a non-empty string")
    if any(c in name for c in "/\\") or name.startswith("."):
        raise JaxplanError(f"{where}: key 'name': {name!r} must not contain '/' or start with '.'")
    kind = raw.get("kind")
    if not isinstance(kind, str) or kind not in KINDS:
        raise JaxplanError(f"{where}: key 'kind': unknown kind {kind!r}; choose one of: {', '.join(sorted(KINDS))}")
    mod = get_kind(kind)
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        raise JaxplanError(f"{where}: key 'description': must be a string")
    batch = raw.get("batch", 8)
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise JaxplanError(f"{where}: key 'batch': must be a positive integer (cases per batched call), got "
                           f"{json.dumps(batch, default=str)}")
    try:
        paper = mod.Paper.model_validate(raw.get("paper", {}))
    except ValidationError as exc:
        raise _one_line(exc, where, ("paper",)) from None
    Params = mod.Params
    grid = _top_grid(raw, Params, kind, where)
    variants = _variants(raw, Params, kind, grid, where)
    cases = []
    keys = [k for k in grid if not any(k in v for v in variants)]
    combos = [(v, combo) for v in variants for combo in itertools.product(*(grid[k] for k in keys))]
    for i, (v, combo) in enumerate(combos):
        values = {**v, **dict(zip(keys, combo))}
        try:
            params = Params.model_validate(values)
        except ValidationError as exc:
            err = exc.errors()[0]
            prefix = (f"variant[{variants.index(v)}]",) if err["loc"] and err["loc"][0] in v else ()
            raise _one_line(exc, where, prefix) from None
        cases.append(Case(i, params, case_hash(kind, params.model_dump(mode="json"))))
    if len({c.hash for c in cases}) != len(cases):
        raise JaxplanError(f"{where}: two cases of the grid are the same after defaults")
    return ExperimentConfig(name.strip(), kind, desc, batch, paper, grid, tuple(cases), where)


def load_config(path: str | os.PathLike) -> ExperimentConfig:
    """Read and validate ``path`` (TOML); raises :class:`JaxplanError` (one line naming the file and key)."""
    p = Path(path)
    if not p.is_file():
        raise JaxplanError(f"config not found: {p}")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise JaxplanError(f"{p}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise JaxplanError(f"{p}: not valid TOML: {exc}") from None
    return parse_config(raw, str(p))


# ------------------------------------------------------------------------ the planner's settings in the kinds
#: The parameters of a kind that are settings of a planner config: kind -> (the config, ``"module:Class"``, and the
#: parameters that are its fields, by the same names). Their defaults are the config's (a kind's default of None:
#: the kind passes nothing and the config's default holds), except those in :data:`DELIBERATE_DEFAULTS`;
#: :func:`config_default_mismatches` lists any other that differs (tests/test_experiments.py). A kind's other
#: parameters (the surface, the pattern's extent, the model's noise) are not planner settings.
CONFIG_PARAMS: dict[str, tuple[str, tuple[str, ...]]] = {
    "wound": ("jaxplan.config:FillConfig", ("point_space", "line_space", "indentation", "width", "perimeter")),
    "scale": ("jaxplan.config:FillConfig", ("width",)),
    "layers": ("jaxplan.layers.config:LayersConfig", ("layer_height", "width", "alternate")),
    "mapping": ("jaxplan.config:MapConfig", ("method", "stp")),
    "tune": ("jaxplan.tune:TuneConfig", ("weight", "solver", "iterations", "min_stp", "max_stp", "sweep")),
}

#: The one place where an experiment deliberately uses another default than its config: (kind, parameter) -> why.
DELIBERATE_DEFAULTS: dict[tuple[str, str], str] = {
    ("wound", "width"): "0.5 mm, the filament of the committed wound-coverage results (experiments/configs/"
                        "wound-coverage.toml sets it too); FillConfig's 0.18 mm is the paper's dense-fill filament "
                        "(Section 3.4), about 2.8x the passes per wound on the kind's model clouds",
    ("scale", "width"): "0.5 mm, the wound kind's filament: the scaling runs time the same fills",
    ("tune", "sweep"): "40: each case compares the tuned F with the best of a 40-point sweep (Table 1); TuneConfig "
                       "sweeps nothing by default (a user's tune_stp call does not pay for the comparison)",
}


def _config_class(spec: str):
    import importlib

    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def config_default_mismatches() -> list[str]:
    """``"kind.param: default X, Class.param Y"`` for each parameter of :data:`CONFIG_PARAMS` whose default differs
    from its config's without a reason in :data:`DELIBERATE_DEFAULTS` (and for a listed reason whose defaults
    agree, or a parameter the config or the kind lacks); empty when the kinds and the configs agree."""
    import dataclasses

    from .kinds import get_kind

    out = []
    for kind, (spec, names) in CONFIG_PARAMS.items():
        cls = _config_class(spec)
        config_fields = {f.name: f for f in dataclasses.fields(cls)}
        params = get_kind(kind).Params.model_fields
        for name in names:
            if name not in config_fields or name not in params:
                out.append(f"{kind}.{name}: not a field of both {cls.__name__} and the kind")
                continue
            ours, theirs = params[name].default, config_fields[name].default
            agree = ours is None or ours == theirs
            if agree == ((kind, name) in DELIBERATE_DEFAULTS):
                why = "listed as deliberate but agrees" if agree else "differs"
                out.append(f"{kind}.{name}: default {ours!r}, {cls.__name__}.{name} {theirs!r} ({why})")
    return out
