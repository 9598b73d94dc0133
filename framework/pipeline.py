"""A pipeline TOML file → a validated `Pipeline` (nothing is computed).

Every problem is collected and reported together; each message names the TOML path, the bad value
and what would be valid. A pipeline can only name installed plugins: a TOML file is data and can
never name a module or a path to import.

File form::

    name = "paper"
    description = "..."
    seed = 0                      # optional
    [rectify]                     # optional: framework step parameters
    alpha = 0.0
    [reconstruct]                 # optional
    smoothing = true
    [stages.enhance]
    plugin = "frangi"
    params = { sigmas = [1.0, 2.0] }
    inputs = { image = "input.image" }   # optional: defaults wire the usual chain
"""
from __future__ import annotations

import difflib
import graphlib
import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import tomllib
from pydantic import Field, ValidationError, field_validator

from .errors import ConfigError, UsageError
from .plugin import KINDS, Params, Plugin
from .registry import Registry, default_registry

_STAGE_NAME = re.compile(r"^[a-z][a-z0-9_-]*$")
_TOP_KEYS = ("name", "description", "seed", "rectify", "reconstruct", "stages")
_STAGE_KEYS = ("plugin", "kind", "params", "inputs")
#: kinds a pipeline must have exactly one stage of: result.json takes tip, centreline and matches from them
REQUIRED_KINDS = ("detector", "tracer", "matcher")
_KIND_PLURAL = {"detector": "detectors", "filter": "filters", "solver": "solvers", "tracer": "tracers", "matcher": "matchers"}


class RectifyParams(Params):
    alpha: float = Field(
        1.0, ge=-1, le=1,
        description="cv2.stereoRectify free scaling: 1 keeps every original pixel (a thread near the border stays in view), 0 only valid pixels, -1 OpenCV's default",
    )

    @field_validator("alpha")
    @classmethod
    def _alpha_range(cls, value: float) -> float:
        if not (0.0 <= value <= 1.0 or value == -1.0):
            raise ValueError("alpha must be in [0, 1], or -1 for OpenCV's default")
        return value


def _reconstruct_params_cls() -> type[Params]:
    from .reconstruct import ReconstructParams

    return ReconstructParams


@dataclass(frozen=True)
class Wire:
    """An input's source: ``stage.output``, or ``input.image`` (stage = "input")."""

    stage: str
    output: str

    def __str__(self) -> str:
        return f"{self.stage}.{self.output}"


@dataclass
class Stage:
    name: str
    kind: str
    plugin: type[Plugin]
    params: Params
    inputs: dict[str, Wire | None]

    @property
    def per_view(self) -> bool:
        return self.plugin.per_view


@dataclass
class Pipeline:
    name: str
    description: str
    source: str
    stages: dict[str, Stage]
    order: list[str]
    rectify: RectifyParams
    reconstruct: Params
    seed: int = 0
    registry: Registry | None = field(default=None, repr=False, compare=False)

    def stage_of_kind(self, kind: str) -> Stage:
        (stage,) = [s for s in self.stages.values() if s.kind == kind]
        return stage

    def config(self) -> dict[str, Any]:
        """The resolved configuration (JSON-able): what result.json records and caches key on."""
        return {
            "name": self.name,
            "seed": self.seed,
            "rectify": self.rectify.model_dump(mode="json"),
            "reconstruct": self.reconstruct.model_dump(mode="json"),
            "stages": {
                n: {
                    "plugin": s.plugin.name,
                    "kind": s.kind,
                    "params": s.params.model_dump(mode="json"),
                    "inputs": {k: str(v) if v else None for k, v in s.inputs.items()},
                }
                for n, s in self.stages.items()
            },
        }

    def digest(self) -> str:
        blob = json.dumps(self.config(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


# ------------------------------------------------------------------------------------ loading
def builtin_files() -> dict[str, Path]:
    """Every TOML file shipped in ``suturekit.pipelines`` (pipelines and ablations), by stem."""
    root = resources.files("suturekit.pipelines")
    return {Path(p.name).stem: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}


def builtin_pipelines() -> dict[str, Path]:
    """The built-in pipelines (the shipped files that are not ablations)."""
    return {n: p for n, p in builtin_files().items() if "ablation" not in tomllib.loads(p.read_text(encoding="utf-8"))}


def resolve_pipeline_path(spec: str) -> Path:
    """A built-in pipeline's name (``paper``) or a path to a TOML file."""
    builtins = builtin_pipelines()
    if spec in builtins and not os.path.exists(spec):
        return builtins[spec]
    path = Path(spec)
    if not path.is_file():
        hint = _did_you_mean(spec, list(builtins))
        raise UsageError(
            f"{spec}: pipeline not found: neither a file nor a built-in pipeline{hint} (built-in: {', '.join(sorted(builtins))})"
        )
    return path


def read_toml(path: Path) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise UsageError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: malformed TOML: {exc}") from None


def load_pipeline(spec: str | os.PathLike, overrides: list[str] = (), registry: Registry | None = None) -> Pipeline:
    """Read, override (``stage.param=value``) and validate a pipeline file or built-in name."""
    path = resolve_pipeline_path(str(spec))
    data = read_toml(path)
    data = apply_overrides(data, overrides, source=str(path))
    return validate_pipeline(data, source=str(path), registry=registry)


# ---------------------------------------------------------------------------------- overrides
def parse_value(text: str) -> Any:
    """A ``--set`` value as TOML (numbers, booleans, arrays, quoted strings), else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignments(pairs: list[str], option: str) -> dict[str, Any]:
    """``NAME=VALUE`` strings (a script's repeatable option, e.g. a benchmark's ``--param``) as a
    dict, each value read as `parse_value` reads a ``--set`` value; a malformed one is a
    `UsageError` naming ``option``."""
    out: dict[str, Any] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"{option} {pair!r}: expected NAME=VALUE")
        out[name.strip()] = parse_value(value.strip())
    return out


def apply_overrides(data: dict[str, Any], overrides: list[str], source: str = "") -> dict[str, Any]:
    """Apply ``stage.param=value`` (or ``stage.plugin=name``, ``rectify.x=v``, ``reconstruct.x=v``)."""
    if not overrides:
        return data
    data = json.loads(json.dumps(data))  # deep copy of plain TOML data
    stages = data.get("stages") if isinstance(data.get("stages"), dict) else {}
    errors = []
    for item in overrides:
        key, sep, value = item.partition("=")
        parts = key.strip().split(".")
        if not sep or len(parts) != 2 or not all(parts):
            errors.append(f"--set {item!r}: expected STAGE.PARAM=VALUE")
            continue
        target, param = parts
        parsed = parse_value(value.strip())
        if target in ("rectify", "reconstruct"):
            data.setdefault(target, {})[param] = parsed
        elif target in stages:
            if param in ("plugin", "kind"):
                stages[target][param] = parsed
                if param == "plugin":
                    stages[target].pop("params", None)  # a swap replaces plugin and params together
            else:
                stages[target].setdefault("params", {})[param] = parsed
        else:
            hint = _did_you_mean(target, list(stages) + ["rectify", "reconstruct"])
            errors.append(f"--set {item!r}: stage '{target}' does not exist{hint} (stages: {', '.join(stages)})")
    if errors:
        raise ConfigError(errors, source)
    return data


# --------------------------------------------------------------------------------- validation
def _did_you_mean(word: str, options: list[str]) -> str:
    close = difflib.get_close_matches(str(word), options, n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ""


def _fmt_value(value: Any) -> str:
    text = json.dumps(value) if isinstance(value, (list, dict, str, bool)) or value is None else repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _params_errors(exc: ValidationError, prefix: str) -> list[str]:
    out = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"])
        path = f"{prefix}.{loc}" if loc else prefix
        if err["type"] == "extra_forbidden":
            out.append(f"[{path}] unknown parameter")
        else:
            got = f" (got {_fmt_value(err['input'])})" if "input" in err and not isinstance(err["input"], dict) else ""
            out.append(f"{path}: {err['msg']}{got}")
    return out


def _validate_params(cls: type[Params], raw: Any, prefix: str, errors: list[str]) -> Params | None:
    if raw is None:
        raw = {}
    if not isinstance(raw, dict):
        errors.append(f"[{prefix}] must be a table of parameters (got {_fmt_value(raw)})")
        return None
    try:
        return cls(**raw)
    except ValidationError as exc:
        msgs = _params_errors(exc, prefix)
        for i, m in enumerate(msgs):
            if m.endswith("unknown parameter"):
                bad = m[1 : m.index("]")].rsplit(".", 1)[-1]
                valid = list(cls.model_fields)
                msgs[i] = f"{m} '{bad}'{_did_you_mean(bad, valid)} (parameters: {', '.join(valid) or 'none'})"
        errors.extend(msgs)
        return None


def _choose_plugin(registry: Registry, stage: str, raw: dict[str, Any], errors: list[str]) -> tuple[str, type[Plugin]] | None:
    name = raw.get("plugin")
    kind = raw.get("kind")
    where = f"stages.{stage}.plugin"
    if name is None:
        errors.append(f"[{where}] missing: every stage names a plugin (installed: {_installed(registry)})")
        return None
    if not isinstance(name, str):
        errors.append(f"[{where}] must be a plugin name (got {_fmt_value(name)})")
        return None
    if kind is not None and kind not in KINDS:
        errors.append(f"[stages.{stage}.kind] unknown kind {_fmt_value(kind)}{_did_you_mean(str(kind), list(KINDS))} (kinds: {', '.join(KINDS)})")
        return None
    kinds = registry.kinds_of(name)
    if kind is not None:
        kinds = [k for k in kinds if k == kind]
    if not kinds:
        pool = registry.names(kind) if kind else registry.all_names()
        close = difflib.get_close_matches(name, pool, n=1, cutoff=0.6)
        if close:
            k = kind or registry.kinds_of(close[0])[0]
            errors.append(
                f"[{where}] unknown plugin '{name}'; did you mean '{close[0]}'? ({_KIND_PLURAL[k]}: {', '.join(registry.names(k))})"
            )
        elif kind:
            errors.append(f"[{where}] unknown plugin '{name}' ({_KIND_PLURAL[kind]}: {', '.join(registry.names(kind))})")
        else:
            errors.append(f"[{where}] unknown plugin '{name}' (installed: {_installed(registry)})")
        return None
    if len(kinds) > 1:
        errors.append(f"[{where}] '{name}' is a plugin of several kinds ({', '.join(kinds)}); add kind = \"...\" to the stage")
        return None
    return kinds[0], registry.get(kinds[0], name)


def _installed(registry: Registry) -> str:
    parts = [f"{_KIND_PLURAL[k]}: {', '.join(registry.names(k))}" for k in KINDS if registry.names(k)]
    return "; ".join(parts) or "none"


def validate_pipeline(data: dict[str, Any], source: str = "<pipeline>", registry: Registry | None = None) -> Pipeline:
    """Check a parsed pipeline and resolve its wiring; raise `ConfigError` listing every problem."""
    registry = registry or default_registry()
    errors: list[str] = []

    for key in data:
        if key not in _TOP_KEYS:
            errors.append(f"[{key}] unknown key{_did_you_mean(key, list(_TOP_KEYS))} (keys: {', '.join(_TOP_KEYS)})")
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str) or not _STAGE_NAME.match(name):
        errors.append(f"[name] must be a lower-case name like 'paper' (got {_fmt_value(name)})")
    description = data.get("description", "")
    if not isinstance(description, str):
        errors.append(f"[description] must be a string (got {_fmt_value(description)})")
    seed = data.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        errors.append(f"[seed] must be a non-negative integer (got {_fmt_value(seed)})")
    rectify = _validate_params(RectifyParams, data.get("rectify"), "rectify", errors)
    reconstruct = _validate_params(_reconstruct_params_cls(), data.get("reconstruct"), "reconstruct", errors)

    raw_stages = data.get("stages")
    if not isinstance(raw_stages, dict) or not raw_stages:
        errors.append("[stages] missing or empty: a pipeline needs stages (e.g. [stages.detect] plugin = \"manual\")")
        raw_stages = {}

    chosen: dict[str, tuple[str, type[Plugin], Params | None, dict[str, Any]]] = {}
    for sname, raw in raw_stages.items():
        if not _STAGE_NAME.match(sname) or sname == "input":
            errors.append(f"[stages.{sname}] stage names are lower-case letters, digits, '-' and '_' ('input' is reserved)")
            continue
        if not isinstance(raw, dict):
            errors.append(f"[stages.{sname}] must be a table (got {_fmt_value(raw)})")
            continue
        for key in raw:
            if key not in _STAGE_KEYS:
                errors.append(f"[stages.{sname}.{key}] unknown key{_did_you_mean(key, list(_STAGE_KEYS))} (keys: {', '.join(_STAGE_KEYS)})")
        picked = _choose_plugin(registry, sname, raw, errors)
        if picked is None:
            continue
        kind, cls = picked
        params = _validate_params(cls.Params, raw.get("params"), f"stages.{sname}.params", errors)
        inputs = raw.get("inputs", {})
        if not isinstance(inputs, dict):
            errors.append(f"[stages.{sname}.inputs] must be a table like {{ image = \"input.image\" }}")
            inputs = {}
        chosen[sname] = (kind, cls, params, inputs)

    # exactly one stage of each kind the result is built from
    for kind in REQUIRED_KINDS:
        have = [n for n, c in chosen.items() if c[0] == kind]
        if len(have) != 1 and len(chosen) == len(raw_stages):
            if not have:
                errors.append(f"[stages] no {kind} stage: the result needs exactly one ({_KIND_PLURAL[kind]}: {', '.join(registry.names(kind))})")
            else:
                errors.append(f"[stages] {len(have)} {kind} stages ({', '.join(have)}): the result needs exactly one")

    stages: dict[str, Stage] = {}
    for sname, (kind, cls, params, raw_inputs) in chosen.items():
        wires = _wire_inputs(sname, cls, raw_inputs, chosen, raw_stages, errors)
        if params is not None and wires is not None:
            stages[sname] = Stage(sname, kind, cls, params, wires)

    order: list[str] = []
    if stages and len(stages) == len(raw_stages):
        graph = {n: {w.stage for w in s.inputs.values() if w and w.stage != "input"} for n, s in stages.items()}
        try:
            order = list(graphlib.TopologicalSorter(graph).static_order())
        except graphlib.CycleError as exc:
            cycle = exc.args[1]
            errors.append(f"[stages] the inputs form a cycle: {' -> '.join(cycle)}")

    if errors:
        raise ConfigError(errors, source)
    return Pipeline(
        name=name, description=description, source=source, stages=stages, order=order,
        rectify=rectify, reconstruct=reconstruct, seed=seed, registry=registry,  # type: ignore[arg-type]
    )


def _wire_inputs(
    sname: str,
    cls: type[Plugin],
    raw_inputs: dict[str, Any],
    chosen: dict[str, tuple[str, type[Plugin], Params | None, dict[str, Any]]],
    raw_stages: dict[str, Any],
    errors: list[str],
) -> dict[str, Wire | None] | None:
    ok = True
    wires: dict[str, Wire | None] = {}
    for key in raw_inputs:
        if key not in cls.inputs:
            errors.append(
                f"[stages.{sname}.inputs.{key}] '{cls.name}' has no input '{key}'{_did_you_mean(key, list(cls.inputs))} (inputs: {', '.join(cls.inputs)})"
            )
            ok = False
    for iname, spec in cls.inputs.items():
        where = f"stages.{sname}.inputs.{iname}"
        if iname in raw_inputs:
            ref = raw_inputs[iname]
            if not isinstance(ref, str) or ref.count(".") != 1:
                errors.append(f"[{where}] must be \"stage.output\" (got {_fmt_value(ref)})")
                ok = False
                continue
            src_stage, src_out = ref.split(".")
            if src_stage == "input":
                if src_out != "image":
                    errors.append(f"[{where}] 'input' has only the output 'image' (got '{src_out}')")
                    ok = False
                elif spec.type.name != "image":
                    errors.append(f"[{where}] type mismatch: input.image is an image, '{iname}' takes {spec.type}")
                    ok = False
                else:
                    wires[iname] = Wire("input", "image")
                continue
            if src_stage not in raw_stages:
                hint = _did_you_mean(src_stage, list(raw_stages))
                errors.append(f"[{where}] stage '{src_stage}' does not exist{hint} (stages: {', '.join(raw_stages)})")
                ok = False
                continue
            if src_stage not in chosen:
                ok = False  # its own error is already reported
                continue
            _, src_cls, _, _ = chosen[src_stage]
            if src_out not in src_cls.outputs:
                hint = _did_you_mean(src_out, list(src_cls.outputs))
                errors.append(
                    f"[{where}] stage '{src_stage}' has no output '{src_out}'{hint} (outputs: {', '.join(src_cls.outputs)})"
                )
                ok = False
                continue
            if not _compatible(src_cls, src_out, cls, iname, where, errors):
                ok = False
                continue
            wires[iname] = Wire(src_stage, src_out)
        else:
            src_kind, src_out = spec.source.split(".")
            if src_kind == "input":
                wires[iname] = Wire("input", src_out)
                continue
            providers = [n for n, c in chosen.items() if c[0] == src_kind and n != sname]
            if len(providers) == 1:
                # an optional input its provider does not give (a plugin of an older kind) stays unwired
                given = src_out in chosen[providers[0]][1].outputs
                wires[iname] = Wire(providers[0], src_out) if given or not spec.optional else None
            elif spec.optional and not providers:
                wires[iname] = None
            elif not providers:
                if len(chosen) == len(raw_stages):  # else the provider may be a stage already in error
                    errors.append(f"[{where}] not wired and the pipeline has no {src_kind} stage to take '{src_out}' from")
                ok = False
            else:
                errors.append(
                    f"[{where}] not wired and several {src_kind} stages could give '{src_out}' ({', '.join(providers)}); write e.g. {iname} = \"{providers[0]}.{src_out}\""
                )
                ok = False
    return wires if ok else None


def _compatible(src_cls: type[Plugin], src_out: str, cls: type[Plugin], iname: str, where: str, errors: list[str]) -> bool:
    out_type = src_cls.outputs[src_out].type
    in_type = cls.inputs[iname].type
    if out_type != in_type:
        errors.append(f"[{where}] type mismatch: '{src_out}' of '{src_cls.name}' is {out_type}, '{iname}' of '{cls.name}' takes {in_type}")
        return False
    if cls.per_view and not src_cls.per_view:
        errors.append(f"[{where}] '{src_cls.name}' is a stereo stage; a per-view stage cannot take its output '{src_out}'")
        return False
    return True
