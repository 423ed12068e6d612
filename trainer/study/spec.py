"""What a study is: a TOML file under ``studies/`` (plus ``--set`` overrides), resolved into
the training runs, evaluations and oracles it needs.

A study file::

    name = "thesis"
    teacher = "heuristic"          # heuristic, claude, openai, fake:assertive or fake:careful
    # teacher_latency_s = 0.0      # [s] a fake teacher's latency for every oracle but rl+async's
    arms = ["rl", "rl+llm", "rl+surrogate"]   # registered arms (trainer.arms) or the file's own
    reference = true               # also evaluate the teacher driving itself (arm "llm")
    # prompts = ["full", "minimal"]  # optional: every shaped arm (and the reference) per variant

    [train]                        # trainer.train options of every run (TrainConfig fields;
    checkpoint_every = 5000        # not those that make the method: an arm sets them)

    [arm."rl+jsrl"]                # a registered arm's options changed (not its method)
    train = { jump_start = 10 }
    [arm."rl+llm+dqfd+shield"]     # an arm of the file's own (trainer.arms.define)
    train = { shaping = "oracle", demonstrations = 2000, shield = true }
    chain = "cache,{teacher}"      # its oracle ({teacher}: the teacher's link); compare, oracle

    [env.highway]                  # one table per env; the key is the env's name
    seeds = [0, 1, 2, 3, 4]
    timesteps = 50000
    config = {}                    # EnvConfig fields of the training setting
    evaluate = { train = 50, dilu = 30 }   # episodes per run in each setting
    [env.highway.arm."rl+surrogate"]       # per-arm changes of this env's grid
    seeds = [0, 1, 2]

    [evaluation]
    seed0 = 1000000                # held-out episodes: setting i, episode k is seed0 + i*100000 + k
    # shield = true                # every run (and the reference) evaluated with the shield too
    # agreement = "heuristic"      # the runs' agreement asked of the heuristic, not the teacher

    [surrogate]                    # the rl+surrogate arm's model
    labels = 3000
    preprocessing = "scene"
    min_confidence = "recommended" # or a number

    [async]                        # the rl+async arm (keys: trainer.study.asynchronous)
    latency_s = 1.5                # [s] of the fake teacher its own oracle asks

    [cost]                         # the counterfactual teacher (trainer.study.cost)
    latency_s = 1.5                # [s] per call; also model, max_tokens, samples

    [report]                       # success-rate non-inferiority lines: arm = [reference, margin]
    noninferiority = { "rl+async" = ["rl+llm", 0.05] }

    [choice]                       # screen, choose, confirm (trainer.study.choice; one env)
    score = "success_at_speed"     # the default; or a metric of the report, e.g. "success"
    setting = "dilu"               # the default: validation episodes in DiLu's setting (or train)
    episodes = 50                  # validation episodes per screening run (and the reference)
    seed0 = 1300000                # validation episode k: seed0 + k, apart from the test seeds
    among = ["rl+llm", "rl+dqfd"]  # the candidates (default: every arm of the study)
    confirm_seeds = [3, 4]         # the chosen arm trained on these too, then tested
    also_test = ["rl+llm", "rl+placebo"]  # optional: screening arms tested beside it

    [references."rl (thesis)"]     # committed runs evaluated as an arm (trainer.study.references)
    runs = ["results/models/thesis/highway-rl-s0", "results/models/thesis/highway-rl-s1"]
    note = "trained before the fixes of issue 26 part 3"   # optional, said in the report
    compare = []                   # optional: labels it is compared with (this − that)

With a ``[choice]`` the grid's runs are the screening runs; every one of them (and the ``llm``
reference) is evaluated unshielded on the validation episodes (``eval/val-<setting>/``), the
best candidate by ``score`` is written to ``<out>/choice.json`` once, trained on
``confirm_seeds``, and only it, the screening runs of the arms ``also_test`` names, the
references and the ``llm`` reference are evaluated on the test episodes of ``evaluate`` (with
the shield too under ``[evaluation] shield``).

A **fake teacher** (``teacher = "fake:<profile>"``) is the offline stand-in for a real LLM
(:mod:`trainer.study.teachers`: ``python -m fakes.teacher`` servers behind the ``claude`` link).

Every key can be overridden: ``--set env.highway.timesteps=300`` (TOML; a bare word: a string).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from oracle_service.contract.schemas import PROMPT_VARIANTS
from trainer import arms as registry
from trainer.arms import Arm
from trainer.envs import EnvConfig, preset
from trainer.study import choice as choosing
from trainer.study import references as committed
from trainer.study.asynchronous import AsyncSpec
from trainer.study.choice import ChoiceSpec
from trainer.study.errors import StudyError
from trainer.study.grid import SETTINGS, RunSpec, Teaching, env_runs, slug
from trainer.study.references import Reference
from trainer.study.teachers import FAKE, FAKE_PROFILES, LLM_LINKS

__all__ = ["AsyncSpec", "RunSpec", "Study", "StudyError", "SurrogateSpec", "load", "slug"]

AGREEMENT = ("teacher", "heuristic")  # [evaluation] agreement: whom the runs' column asks
SETTING_STRIDE = 100_000  # episode seeds of setting i start at seed0 + i * SETTING_STRIDE


@dataclass(frozen=True)
class SurrogateSpec:
    labels: int = 3000  # teacher labels the surrogate is fitted on (surrogate.dataset)
    preprocessing: str = "scene"  # surrogate.fit's preset
    model: str = "all"  # surrogate.fit --model (all: the best by held-out macro-F1)
    min_confidence: float | str = "recommended"  # served threshold, or the fit's recommendation
    seed: int = 0  # of the dataset's episodes and the fit


@dataclass(frozen=True)
class Study:
    name: str
    teacher: str
    arms: tuple[str, ...]
    reference: bool
    runs: tuple[RunSpec, ...]
    seed0: int
    batch: int
    surrogate: SurrogateSpec
    cost: dict[str, Any]
    source: dict[str, Any] = field(repr=False)  # the resolved TOML, for study.json
    prompts: tuple[str, ...] | None = None  # the prompt variants compared (None: one)
    teacher_latency_s: float = 0.0  # [s] a fake teacher's latency but for rl+async
    async_spec: AsyncSpec = field(default_factory=AsyncSpec)
    # success-rate non-inferiority: arm -> (the arm it is compared with, margin in [0, 1])
    noninferiority: dict[str, tuple[str, float]] = field(default_factory=dict)
    # the registered arms with the study file's [arm] tables applied (trainer.arms.catalog)
    catalog: Mapping[str, Arm] = field(default_factory=lambda: registry.ARMS, repr=False)
    shield: bool = False  # evaluate every run and the reference with the shield too
    choice: ChoiceSpec | None = None  # screen, choose one arm, confirm it (trainer.study.choice)
    references: tuple[Reference, ...] = ()  # committed runs evaluated as arms, never trained
    chosen: str | None = None  # the arm choice.json names (its confirmation runs are in runs)
    # whom the trained runs' (and committed references') evaluations ask for their agreement
    # column: "teacher" (the evaluation oracle, cache,<teacher>) or "heuristic" (cache,heuristic:
    # a slow LLM teacher is then asked only by the llm reference, the teacher driving)
    agreement: str = "teacher"

    def is_confirmation(self, run: RunSpec) -> bool:
        """Whether ``run`` is one of the chosen arm's confirmation runs (not a screening run)."""
        return (
            self.choice is not None
            and run.arm == self.chosen
            and run.env == self.choice.env
            and run.seed in self.choice.confirm_seeds
        )

    @property
    def screening(self) -> tuple[RunSpec, ...]:
        """The grid's runs of the study file (all of them but the confirmation runs)."""
        return tuple(run for run in self.runs if not self.is_confirmation(run))

    def arm(self, name: str) -> Arm:
        """The arm ``name`` as this study defines it (an arm label's ``/<prompt>`` dropped)."""
        return registry.get(registry.base_name(name), self.catalog)

    @property
    def teacher_link(self) -> str:
        """The oracle link that teaches: ``claude`` for a fake teacher."""
        return _link(self.teacher)

    @property
    def fake_profile(self) -> str | None:
        """The fake teacher's profile (``assertive`` of ``fake:assertive``); None otherwise."""
        return self.teacher.removeprefix(FAKE) if self.teacher.startswith(FAKE) else None

    @property
    def prompt(self) -> str:
        """The prompt variant of a study that compares none."""
        return str(self.runs[0].train.get("prompt", "full"))

    def envs(self) -> list[str]:
        return list(dict.fromkeys(run.env for run in self.runs))

    def settings_of(self, env: str) -> dict[str, int]:
        """setting -> episodes per run of ``env`` (the same for all its runs)."""
        return dict(next(run.evaluate for run in self.runs if run.env == env))

    def eval_seed0(self, setting: str) -> int:
        return self.seed0 + SETTINGS.index(setting) * SETTING_STRIDE

    def setting_config(self, env: str, setting: str) -> EnvConfig:
        if setting == "dilu":
            return preset("dilu")
        return next(run.env_config for run in self.runs if run.env == env)

    @property
    def uses_surrogate(self) -> bool:
        return any(run.definition.surrogate for run in self.runs)

    @property
    def uses_async(self) -> bool:
        return any(run.definition.asynchronous for run in self.runs)


def _merge(base: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def parse_override(text: str) -> dict[str, Any]:
    """``"env.highway.timesteps=300"`` -> ``{"env": {"highway": {"timesteps": 300}}}``."""
    if "=" not in text:
        raise StudyError(f"--set {text!r}: expected KEY=VALUE (e.g. env.highway.timesteps=300)")
    key, value = text.split("=", 1)
    for candidate in (value, '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'):
        try:
            return tomllib.loads(f"{key.strip()} = {candidate}")
        except tomllib.TOMLDecodeError:
            continue
    raise StudyError(f"--set {text!r}: {key!r} is not a TOML key")


def load(path: Path, overrides: list[str] = ()) -> Study:  # type: ignore[assignment]
    """The study of TOML file ``path`` with ``--set`` overrides applied; raises StudyError."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise StudyError(f"cannot read study file {path}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"study file {path} is not valid TOML: {exc}") from exc
    for text in overrides:
        data = _merge(data, parse_override(text))
    return resolve(data, default_name=Path(path).stem)


def _check_keys(where: str, table: dict[str, Any], known: set[str]) -> None:
    unknown = sorted(set(table) - known)
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")


def resolve(data: dict[str, Any], default_name: str = "study") -> Study:
    """The :class:`Study` of a parsed study file; raises StudyError naming what is wrong."""
    top = {"name", "teacher", "arms", "reference", "train", "env", "evaluation", "surrogate"}
    top |= {"prompts", "teacher_latency_s", "async", "report", "arm", "choice", "references"}
    _check_keys("study", data, top | {"cost"})
    _check_keys("[cost]", data.get("cost", {}), {"model", "latency_s", "max_tokens", "samples"})
    try:
        catalog = registry.catalog(data.get("arm"))
    except ValueError as exc:
        raise StudyError(str(exc)) from exc
    arms = tuple(data.get("arms", registry.DEFAULT_ARMS))
    bad = [a for a in arms if a not in catalog]
    if bad or not arms or len(set(arms)) != len(arms):
        raise StudyError(f"arms {list(arms)}: choose among {list(catalog)}, each once")
    definitions = [catalog[a] for a in arms]
    teacher, latency, async_spec = _teacher(data, definitions)
    train = dict(data.get("train", {}))
    method = sorted(set(train) & set(registry.METHOD_FIELDS))
    if method:
        raise StudyError(
            f"[train] {method}: these make a run's method, an arm's options: set them on an "
            f'arm ([arm."<name>"] train), or define an arm of the study\'s own'
        )
    _check_keys("[train]", train, registry.trainable())
    if "net_arch" in train:
        train["net_arch"] = tuple(train["net_arch"])
    prompts = data.get("prompts")
    if prompts is not None:
        if not isinstance(prompts, list) or not prompts or len(set(prompts)) != len(prompts):
            raise StudyError(f"prompts must be a list of distinct variants, got {prompts!r}")
        bad = [p for p in prompts if p not in PROMPT_VARIANTS]
        if bad:
            raise StudyError(f"prompts {bad}: choose among {list(PROMPT_VARIANTS)}")
        if "prompt" in train:
            raise StudyError("set either prompts (a list to compare) or [train] prompt, not both")
        prompts = tuple(prompts)
    envs = data.get("env")
    if not isinstance(envs, dict) or not envs:
        raise StudyError("a study needs at least one [env.<name>] table (highway, roundabout)")
    teaching = Teaching(train, prompts, teacher, _link(teacher))
    runs: list[RunSpec] = []
    for env, table in envs.items():
        runs += env_runs(env, table, definitions, teaching, catalog)
    evaluation = dict(data.get("evaluation", {}))
    _check_keys("[evaluation]", evaluation, {"seed0", "batch", "shield", "agreement"})
    shield = evaluation.get("shield", False)
    if not isinstance(shield, bool):
        raise StudyError(f"[evaluation] shield must be true or false, got {shield!r}")
    agreement = evaluation.get("agreement", "teacher")
    if agreement not in AGREEMENT:
        raise StudyError(f"[evaluation] agreement: one of {list(AGREEMENT)}, not {agreement!r}")
    surrogate = dict(data.get("surrogate", {}))
    _check_keys("[surrogate]", surrogate, {f.name for f in dataclasses.fields(SurrogateSpec)})
    spec = SurrogateSpec(**surrogate)
    mc = spec.min_confidence
    if not (mc == "recommended" or (isinstance(mc, int | float) and 0 <= mc <= 1)):
        raise StudyError(
            f"[surrogate] min_confidence must be 'recommended' or in [0, 1], got {mc!r}"
        )
    if spec.labels < 1:
        raise StudyError(f"[surrogate] labels must be >= 1, got {spec.labels}")
    seed0 = evaluation.get("seed0", 1_000_000)
    if not isinstance(seed0, int) or seed0 < 10_000:
        # Training episodes: the first of a run is env.reset(seed=seed); keep evaluation apart.
        raise StudyError(f"[evaluation] seed0 must be an integer >= 10000, got {seed0!r}")
    names = [run.name for run in runs]
    if len(set(names)) != len(names):
        raise StudyError("two runs of the grid have the same name")
    report = dict(data.get("report", {}))
    _check_keys("[report]", report, {"noninferiority"})
    batch = int(evaluation.get("batch", 16))
    test_seeds = _test_seeds(runs, seed0)
    choice = None
    if "choice" in data:
        seeds: dict[str, list[int]] = {}
        for run in runs:
            seeds.setdefault(run.arm, []).append(run.seed)
        choice = choosing.parse(
            data["choice"], arms=arms, seeds=seeds, envs=list(dict.fromkeys(r.env for r in runs)),
            test_seeds=test_seeds, reference=bool(data.get("reference", True)),
            prompts=prompts is not None,
        )  # fmt: skip
    references = committed.parse(
        data.get("references"), envs={r.env for r in runs}, labels=set(catalog)
    )
    return Study(
        name=str(data.get("name", default_name)),
        teacher=teacher,
        arms=arms,
        reference=bool(data.get("reference", True)),
        runs=tuple(runs),
        seed0=seed0,
        batch=batch,
        surrogate=spec,
        cost=dict(data.get("cost", {})),
        source=data,
        prompts=prompts,
        teacher_latency_s=float(latency),
        async_spec=async_spec,
        noninferiority=_noninferiority(report.get("noninferiority", {}), arms),
        catalog=catalog,
        shield=shield,
        choice=choice,
        references=references,
        agreement=agreement,
    )


def _test_seeds(runs: list[RunSpec], seed0: int) -> dict[str, range]:
    """setting -> the episode seeds of its test episodes (the most any env's runs have)."""
    out = {}
    for i, setting in enumerate(SETTINGS):
        n = max((run.evaluate.get(setting, 0) for run in runs), default=0)
        start = seed0 + i * SETTING_STRIDE
        out[setting] = range(start, start + n)
    return out


def _link(teacher: str) -> str:
    """The oracle link that asks ``teacher``: ``claude`` for a fake one."""
    return "claude" if teacher.startswith(FAKE) else teacher


def _teacher(data: dict[str, Any], arms: list[Arm]) -> tuple[str, float, AsyncSpec]:
    """The teacher, a fake teacher's latency and the ``[async]`` settings, checked."""
    teacher = data.get("teacher", "heuristic")
    llms = [*LLM_LINKS, *(FAKE + p for p in FAKE_PROFILES)]
    if teacher not in ("heuristic", *llms):
        raise StudyError(f"teacher {teacher!r}: choose among {['heuristic', *llms]}")
    fake = teacher.startswith(FAKE)
    latency = data.get("teacher_latency_s", 0.0)
    if "teacher_latency_s" in data and not fake:
        raise StudyError(f"teacher_latency_s is a fake teacher's latency; teacher is {teacher!r}")
    if not isinstance(latency, int | float) or isinstance(latency, bool) or not 0 <= latency < 600:
        raise StudyError(f"teacher_latency_s must be seconds in [0, 600), got {latency!r}")
    table = data.get("async", {})
    if not isinstance(table, dict):
        raise StudyError(f"[async] must be a table, got {table!r}")
    _check_keys("[async]", table, {f.name for f in dataclasses.fields(AsyncSpec)})
    if "latency_s" in table and not fake:
        raise StudyError(f"[async] latency_s is a fake teacher's latency; teacher is {teacher!r}")
    for arm in arms:
        if arm.llm_teacher and teacher not in llms:
            raise StudyError(
                f"arm {arm.name} needs an LLM teacher ({arm.llm_teacher}), not teacher "
                f"{teacher!r}: choose among {llms}"
            )
    return teacher, float(latency), AsyncSpec(**table)


def _noninferiority(table: Any, arms: tuple[str, ...]) -> dict[str, tuple[str, float]]:
    """``{"rl+async" = ["rl+llm", 0.05]}``: arm -> (the arm it must not be worse than, margin)."""
    where = "[report] noninferiority"
    if not isinstance(table, dict):
        raise StudyError(f'{where} must be a table, e.g. {{ "rl+async" = ["rl+llm", 0.05] }}')
    out = {}
    for arm, value in table.items():
        if not (isinstance(value, list) and len(value) == 2 and isinstance(value[0], str)):
            raise StudyError(f'{where}."{arm}" must be [reference arm, margin], got {value!r}')
        reference, margin = value
        for name in (arm, reference):
            if name not in arms:
                raise StudyError(f"{where}: arm {name!r} is not an arm of the study {list(arms)}")
        if arm == reference:
            raise StudyError(f'{where}."{arm}": an arm is compared with another arm')
        if not isinstance(margin, int | float) or isinstance(margin, bool) or not 0 < margin < 1:
            raise StudyError(f'{where}."{arm}": margin must be in (0, 1), got {margin!r}')
        out[arm] = (reference, float(margin))
    return out
