"""One study's specification: the ablation flow's single parameter, built by ``tgm ablate`` and passed by the
deployment (prefect.yaml), validated once; its variants' configs are planned once (``StudySpec.configs``)."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, PrivateAttr, ValidationError, model_validator

from tgm.core.io import state_dir


class AblationParameterError(ValueError):
    """A study parameter that cannot run, phrased for the person who typed it."""


RUNNERS = "local, dask-local, dask://HOST:PORT"
SWEEP_LABELS = {"demos.episodes_per_task": "demos per task"}   # a sweep's x axis, where not the key itself


def check_runner(value: str) -> str:
    """local, dask-local or dask://HOST:PORT (a free-form address, so a checked string)."""
    if value in ("local", "dask-local") or (value.startswith(("dask://", "tcp://")) and ":" in value.split("://", 1)[1]):
        return value
    raise AblationParameterError(f"{value!r} is not one of {RUNNERS}")


class StudySpec(BaseModel):
    """What a study runs. ``variants``: default the six of Tables I-III; ``seed``: the demos' first seed;
    ``train_seeds``: default the preset's ``train.seeds``, else ``train.seed``; ``overrides`` (``key=value``) apply
    to every variant, ``variant_overrides`` to one; ``refresh``: stages to recompute; ``runner``: the task runner
    (``make_task_runner``); ``sweep`` (``KEY=V1,V2,..``, a numeric config key of scale): one study per value
    (``points``), each with ``sweep_value`` set and ``KEY=V`` added to ``overrides``. Strings may name environment
    variables (``${env:NAME}``, ``tgm.track.secrets``) instead of holding secrets: the flow-run parameters keep the
    references."""
    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: str = "quick"
    variants: list[str] | None = None
    tasks: list[str] | None = None
    seed: int | None = None
    train_seeds: list[int] | None = None
    tracking_uri: str | None = None
    experiment: str | None = None
    runner: str = "local"
    refresh: list[str] = []
    overrides: list[str] = []
    variant_overrides: dict[str, list[str]] = {}
    work_dir: str | None = None
    sweep: str | None = None
    sweep_value: str | None = None
    _configs: dict | None = PrivateAttr(default=None)
    _points: list | None = PrivateAttr(default=None)

    @model_validator(mode="after")
    def _plannable(self):
        """Every value is checked, and every variant's config built, before any work starts."""
        self.configs   # noqa: B018 - builds (and caches) the configs, or raises
        self.work      # noqa: B018 - a work_dir that is not a local path is refused here
        self.points    # noqa: B018 - every point of a sweep is planned too
        return self

    @classmethod
    def of(cls, spec: StudySpec | dict | None = None, **fields) -> StudySpec:
        """A validated spec from a spec, a mapping (a deployment's parameter) or fields; a problem is one
        ``AblationParameterError`` that names it."""
        if isinstance(spec, cls) and not fields:
            return spec
        data = {**(spec.model_dump() if isinstance(spec, cls) else dict(spec or {})), **fields}
        try:
            return cls.model_validate(data)
        except ValidationError as e:
            raise AblationParameterError("; ".join(_message(err) for err in e.errors())) from None

    @property
    def configs(self) -> dict:
        """{variant: ExperimentConfig}, built once (``plan_configs``)."""
        if self._configs is None:
            from tgm.track.secrets import reveal

            check_refresh(self.refresh)
            check_runner(self.runner)
            check_experiment(self.experiment, self.preset)
            cfgs = plan_configs(self.preset, self.variants, self.tasks, self.seed, reveal(self.overrides),
                                reveal(self.variant_overrides))
            check_train_seeds(self.train_seeds, next(iter(cfgs.values())))
            self._configs = cfgs
        return self._configs

    @property
    def points(self) -> list[StudySpec]:
        """The studies of a sweep, one per value in the order given (each validated); [] for a single study."""
        if self._points is None:
            self._points = []
            if self.sweep:
                key, values = parse_sweep(self.sweep)
                if self.sweep_value is not None:
                    if self.sweep_value not in values or f"{key}={self.sweep_value}" not in self.overrides:
                        raise AblationParameterError(f"sweep_value {self.sweep_value!r} is not a point of {self.sweep!r}")
                    check_scale_key(key, self.configs)
                else:
                    if any(o.split("=", 1)[0].strip() == key for o in self.overrides):
                        raise AblationParameterError(f"--set {key}=... and --sweep {key}=... both set {key}")
                    self._points = [StudySpec.of(self.model_dump(), sweep_value=v,
                                                 overrides=[*self.overrides, f"{key}={v}"]) for v in values]
        return self._points

    def sweep_tags(self) -> dict[str, str]:
        """A sweep point's study-run tags (``tgm.track.contract``): the key, the value and the point's x
        (training samples = steps x the global batch for ``train.steps``, else the value)."""
        if not (self.sweep and self.sweep_value is not None):
            return {}
        from tgm.track import contract as c

        key, _ = parse_sweep(self.sweep)
        train = next(iter(self.configs.values())).train
        x, label = ((train.steps * train.batch_size, "training samples (steps x batch)") if key == "train.steps"
                    else (float(self.sweep_value), SWEEP_LABELS.get(key, key)))
        return {c.SWEEP_KEY_TAG: key, c.SWEEP_VALUE_TAG: self.sweep_value, c.SWEEP_X_TAG: str(x),
                c.SWEEP_X_LABEL_TAG: label}

    @property
    def variant_names(self) -> list[str]:
        return list(self.configs)

    @property
    def experiment_name(self) -> str:
        """``experiment``, default ``tgm-<preset>`` (a sweep's: ``tgm-<preset>-sweep``, every point in it)."""
        return check_experiment(self.experiment, self.preset + ("-sweep" if self.sweep else ""))

    @property
    def seeds(self) -> list[int]:
        """The training seeds every variant trains on."""
        return check_train_seeds(self.train_seeds, next(iter(self.configs.values())))

    @property
    def work(self) -> Path:
        from tgm_flows.common import local_work_dir     # a URL (s3://...) is refused

        return local_work_dir(self.work_dir) if self.work_dir else state_dir() / "work"

    def uri(self) -> str:
        """The tracking URI (references resolved): the spec's, else the config's, else the project's store."""
        from tgm.track.mlflow_store import resolve_tracking_uri
        from tgm.track.secrets import reveal

        return resolve_tracking_uri(reveal(self.tracking_uri) or next(iter(self.configs.values())).tracking.uri)

    def hidden(self) -> StudySpec:
        """This spec with every credential (URI userinfo, secret-looking ``--set`` values) replaced by a
        ``${env:NAME}`` reference, as the flow-run parameters hold it; the planned configs are kept."""
        from tgm.track.secrets import hide, hide_overrides

        out = self.model_copy(update={
            "tracking_uri": hide(self.tracking_uri), "overrides": hide_overrides(self.overrides),
            "variant_overrides": {v: hide_overrides(o) for v, o in self.variant_overrides.items()}})
        out._configs, out._points = self._configs, None   # a sweep's points are re-planned from the references
        return out

    def logged_params(self) -> dict:
        """The study run's parameters (the secrets stay references)."""
        return {"preset": self.preset, "variants": self.variant_names,
                "tasks": next(iter(self.configs.values())).demos.tasks, "train_seeds": self.seeds,
                "overrides": list(self.overrides), "variant_overrides": dict(self.variant_overrides),
                **({"sweep": self.sweep} if self.sweep else {})}


def _message(err: dict) -> str:
    msg = str(err.get("msg", ""))
    msg = msg.removeprefix("Value error, ")
    loc = ".".join(str(x) for x in err.get("loc", ()))
    return f"{loc}: {msg}" if loc else msg


def parse_sweep(sweep: str) -> tuple[str, list[str]]:
    """``KEY=V1,V2,..`` -> (KEY, [V1, V2, ..]): two or more distinct numbers."""
    key, sep, vals = str(sweep).partition("=")
    key, values = key.strip(), [v.strip() for v in vals.split(",") if v.strip()]
    if not sep or "." not in key or len(values) < 2:
        raise AblationParameterError(f"--sweep {sweep!r} must look like section.key=V1,V2[,...] (two values or more)")
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        raise AblationParameterError(f"--sweep {sweep!r}: the values must be numbers") from None
    if len(set(numbers)) != len(numbers):
        raise AblationParameterError(f"--sweep {sweep!r} repeats a value")
    return key, values


def check_scale_key(key: str, configs: dict) -> None:
    """A sweep's key names a number of the config (steps, demos per task, ...), the same in every variant."""
    values = set()
    for cfg in configs.values():
        node = cfg
        for part in key.split("."):
            if not hasattr(node, part):
                raise AblationParameterError(f"--sweep: {key!r} is not a config key")
            node = getattr(node, part)
        if isinstance(node, bool) or not isinstance(node, (int, float)):
            raise AblationParameterError(f"--sweep: {key!r} is not a number of the config (it is {node!r})")
        values.add(node)
    if len(values) > 1:
        raise AblationParameterError(f"--sweep: {key!r} differs between the variants ({sorted(values)})")


def check_refresh(refresh) -> set[str]:
    """The stages ``refresh`` names, each a stage of the study."""
    from tgm.track.contract import STAGES

    names = set(refresh or [])
    bad = names - set(STAGES)
    if bad:
        raise AblationParameterError(f"unknown stage(s) to refresh {sorted(bad)}; valid: {list(STAGES)}")
    return names


def check_experiment(experiment: str | None, preset: str) -> str:
    """The experiment's name: ``experiment``, default ``tgm-<preset>``, safe to put in a path."""
    from tgm.config import ConfigError, check_name

    try:
        return check_name(experiment or f"tgm-{preset}", "experiment")
    except ConfigError as e:
        raise AblationParameterError(str(e)) from None


def check_train_seeds(train_seeds, cfg) -> list[int]:
    """The training seeds of a study: ``train_seeds``, else the preset's ``train.seeds``, else ``train.seed``."""
    default = cfg.train.seeds or [cfg.train.seed]
    seeds = [int(x) for x in (train_seeds or default)]
    if any(x < 0 for x in seeds) or len(set(seeds)) != len(seeds):
        raise AblationParameterError(f"training seeds must be distinct and >= 0, got {seeds}")
    return seeds


def plan_configs(preset: str, variants=None, tasks=None, seeds=None, overrides=None, variant_overrides=None) -> dict:
    """Each variant's config, every parameter validated. ``overrides`` apply to every variant,
    ``variant_overrides`` ({variant: [key=value, ...]}) to one."""
    from tgm.config import MODEL_VARIANTS, VARIANTS, ConfigError, load_config
    from tgm.sim.tasks import UnknownTaskError, check_tasks

    variants = list(variants or MODEL_VARIANTS)   # the remedy variants run when named (--variants)
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise AblationParameterError(f"unknown variant(s) {unknown}; valid variants: {list(VARIANTS)}")
    extra = list(overrides or [])
    try:
        if tasks:
            check_tasks(tasks)
            extra.append(f"demos.tasks={list(tasks)}")
        if seeds is not None:
            extra.append(f"demos.seed={int(seeds)}")
        vo = dict(variant_overrides or {})
        stray = sorted(set(vo) - set(variants))
        if stray:
            raise AblationParameterError(f"overrides for variant(s) {stray} that are not in this study {variants}")
        return {v: load_config(preset, v, extra + list(vo.get(v, []))) for v in variants}
    except (ConfigError, UnknownTaskError) as e:
        raise AblationParameterError(str(e)) from None
