"""Ablation runs: plugin combinations x scenes, cached per (variant, scene), scored and reported.

File form (design §5)::

    base = "paper"                     # a pipeline name or path; always validated and run too
    oracle_tip = true                  # optional: feed the truth tips to the manual detector
    [ablation]
    product = { enhance = ["frangi", "sato"], arrival = ["fmm", "mfmm"] }
    exclude = [{ enhance = "sato", arrival = "fmm" }]
    [ablation.variants.frangi-fine]
    stages.enhance = { plugin = "frangi", params = { sigmas = [0.5, 1.0, 1.5] } }

A swap replaces a stage's plugin and params together (no merging), keeps its wiring, and stays
within the stage's kind. Product entries are plugin names or ``{ plugin, params }`` tables.
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ConfigError, UsageError
from .pipeline import Pipeline, read_toml, resolve_pipeline_path, validate_pipeline
from .registry import Registry, default_registry

_VARIANT_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
_TOP_KEYS = ("base", "oracle_tip", "ablation", "name", "description")


@dataclass
class Variant:
    name: str
    data: dict[str, Any]  # the full pipeline TOML data of this variant
    pipeline: Pipeline
    source: str

    @property
    def key(self) -> str:
        return self.pipeline.digest()


@dataclass
class Ablation:
    name: str
    source: str
    variants: list[Variant]
    oracle_tip: bool


def _swap(stage_raw: dict[str, Any], entry: Any) -> dict[str, Any]:
    """A stage with its plugin and params replaced by ``entry`` (a name or {plugin, params}); the
    wiring (inputs) and the kind stay."""
    new = {k: v for k, v in stage_raw.items() if k in ("inputs", "kind")}
    if isinstance(entry, str):
        new["plugin"] = entry
    else:
        new.update({k: v for k, v in entry.items() if k in ("plugin", "params")})
    return new


def _entry_label(entry: Any) -> str:
    return entry if isinstance(entry, str) else str(entry.get("plugin", "?"))


def load_ablation(path: str | os.PathLike, registry: Registry | None = None) -> Ablation:
    """Read an ablation file and validate every variant before anything runs."""
    from .pipeline import builtin_files

    registry = registry or default_registry()
    path = Path(path)
    if not path.is_file() and str(path) in builtin_files():
        path = builtin_files()[str(path)]  # a shipped ablation by name, e.g. "ablation-paper"
    if not path.is_file():
        raise UsageError(f"{path}: ablation file not found")
    data = read_toml(path)
    errors: list[str] = []
    for key in data:
        if key not in _TOP_KEYS:
            errors.append(f"[{key}] unknown key (keys: {', '.join(_TOP_KEYS)})")
    base_spec = data.get("base")
    if not isinstance(base_spec, str):
        raise ConfigError(["[base] missing: name the base pipeline (a built-in name or a path)"], str(path))
    base_path = Path(base_spec) if Path(base_spec).is_absolute() else (path.parent / base_spec)
    base_path = base_path if base_path.is_file() else resolve_pipeline_path(base_spec)
    base_data = read_toml(base_path)
    stages = base_data.get("stages") or {}
    oracle = data.get("oracle_tip", False)
    if not isinstance(oracle, bool):
        errors.append(f"[oracle_tip] must be true or false (got {oracle!r})")
    section = data.get("ablation", {})
    if not isinstance(section, dict):
        errors.append("[ablation] must be a table")
        section = {}
    for key in section:
        if key not in ("product", "exclude", "variants"):
            errors.append(f"[ablation.{key}] unknown key (keys: product, exclude, variants)")

    candidates: list[tuple[str, dict[str, Any], str]] = [("base", base_data, "base")]
    product = section.get("product", {})
    if not isinstance(product, dict):
        errors.append("[ablation.product] must be a table of stage = [plugins]")
        product = {}
    axes = []
    for stage, options in product.items():
        where = f"ablation.product.{stage}"
        if stage not in stages:
            errors.append(f"[{where}] stage '{stage}' is not in the base pipeline (stages: {', '.join(stages)})")
            continue
        if not isinstance(options, list) or not options:
            errors.append(f"[{where}] must be a non-empty list of plugin names or {{ plugin, params }} tables")
            continue
        axes.append((stage, options))
    excludes = section.get("exclude", [])
    if not isinstance(excludes, list) or not all(isinstance(e, dict) for e in excludes):
        errors.append("[ablation.exclude] must be a list of { stage = plugin } tables")
        excludes = []
    if axes:
        for combo in itertools.product(*[opts for _, opts in axes]):
            chosen = {stage: entry for (stage, _), entry in zip(axes, combo)}
            labels = {stage: _entry_label(e) for stage, e in chosen.items()}
            if any(all(labels.get(k) == v for k, v in ex.items()) for ex in excludes):
                continue
            variant = copy.deepcopy(base_data)
            for stage, entry in chosen.items():
                variant["stages"][stage] = _swap(stages[stage], entry)
            name = "_".join(labels[s] for s, _ in axes)
            candidates.append((name, variant, f"ablation.product ({', '.join(f'{k}={v}' for k, v in labels.items())})"))
    named = section.get("variants", {})
    if not isinstance(named, dict):
        errors.append("[ablation.variants] must be a table of named variants")
        named = {}
    for vname, spec in named.items():
        where = f"ablation.variants.{vname}"
        if not isinstance(spec, dict) or not isinstance(spec.get("stages"), dict):
            errors.append(f"[{where}] must hold stages.<stage> = {{ plugin, params }}")
            continue
        variant = copy.deepcopy(base_data)
        for stage, entry in spec["stages"].items():
            if stage not in stages:
                errors.append(f"[{where}.stages.{stage}] stage '{stage}' is not in the base pipeline (stages: {', '.join(stages)})")
                continue
            variant["stages"][stage] = _swap(stages[stage], entry)
        candidates.append((vname, variant, where))

    variants: list[Variant] = []
    seen: dict[str, str] = {}
    for vname, vdata, where in candidates:
        if not _VARIANT_NAME.match(vname):
            errors.append(f"[{where}] variant name '{vname}' is not path-safe (letters, digits, '.', '_', '-')")
            continue
        if vname in seen:
            errors.append(f"[{where}] variant name '{vname}' is used twice")
            continue
        seen[vname] = where
        try:
            pipeline = validate_pipeline(vdata, source=f"{path} [{where}]", registry=registry)
        except ConfigError as exc:
            errors.extend(f"[{where}] {e}" for e in exc.errors)
            continue
        base_kinds = {n: s for n, s in variants[0].pipeline.stages.items()} if variants else {}
        for sname, stage in pipeline.stages.items():
            if base_kinds and sname in base_kinds and base_kinds[sname].kind != stage.kind:
                errors.append(f"[{where}] stage '{sname}' must stay a {base_kinds[sname].kind} (got the {stage.kind} '{stage.plugin.name}')")
        variants.append(Variant(vname, vdata, pipeline, where))
    if errors:
        raise ConfigError(errors, str(path))
    name = data.get("name", path.stem)
    return Ablation(name=str(name), source=str(path), variants=variants, oracle_tip=bool(oracle))


def scene_digest(scene: Path) -> str:
    """Content hash of a scene's files: a regenerated scene with other pixels is another scene."""
    h = hashlib.sha256()
    for name in ("left.png", "right.png", "stereo.yml", "truth.json"):
        f = scene / name
        h.update(name.encode())
        h.update(f.read_bytes() if f.is_file() else b"")
    return h.hexdigest()[:16]


def task_key(variant: Variant, scene: Path, oracle_tip: bool) -> str:
    return f"{variant.key}-{'oracle' if oracle_tip else 'detect'}-{scene_digest(scene)}"


# ------------------------------------------------------------------------ executing one task
_RUNNERS: dict[str, Any] = {}  # per worker process: models load once, not per scene


def run_task(variant_data: dict[str, Any], variant_source: str, scene: str, oracle_tip: bool) -> dict[str, Any]:
    """Run one (variant, scene) in this process; a failure is a row, never an exception."""
    from .api import _with_manual_tips
    from .evaluate import run_scene

    def make_pipeline(truth: dict[str, Any]) -> Pipeline:
        data = variant_data
        if oracle_tip:
            data = _with_manual_tips(data, {v: truth[v]["tip_px"] for v in ("left", "right")})
        return validate_pipeline(data, source=variant_source)

    return run_scene(Path(scene), make_pipeline, runner_cache=_RUNNERS)


def cached_row(cache_dir: Path, key: str) -> dict[str, Any] | None:
    f = cache_dir / f"{key}.json"
    if not f.is_file():
        return None
    try:
        return json.loads(f.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # a damaged cache entry is recomputed
