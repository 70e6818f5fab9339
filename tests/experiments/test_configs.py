"""Every config composes, validates against its schema, and fails early on a wrong key or type."""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import ConfigCompositionException
from hydra.utils import get_class
from omegaconf import OmegaConf
from omegaconf.errors import ConfigKeyError, ValidationError

from anfis_torch.membership import MF_TYPES
from experiments import config as schema

CONF = schema.CONFIG_DIR
# Groups of the two primary configs, and the experiments each primary config takes.
PRIMARY_GROUPS = {
    "pipeline": ["dataset", "vo", "signals", "anfis", "trainer", "fusion", "paths"],
    "table2": ["dataset", "vo", "signals", "anfis", "trainer", "fusion", "cv", "sweep", "paths"],
}
EXPERIMENTS = {
    "pipeline": ["paper_fusion", "tiny"],
    "table2": ["paper_fusion", "paper_table2", "tiny"],
}
LAUNCHERS = {
    "basic": "BasicLauncher",
    "joblib": "JoblibLauncher",
    "local": "JoblibLauncher",
    "submitit_slurm": "SlurmLauncher",
    "slurm": "SlurmLauncher",
}


def _options(group: str) -> list[str]:
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))


def _compose(config_name: str, overrides: list[str], tmp_path: Path):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(
            config_name,
            overrides=[f"paths.output_dir={tmp_path}", *overrides],
            return_hydra_config=True,
        )
    HydraConfig.instance().set_config(cfg)
    return cfg


def _needs_root(group: str, option: str) -> list[str]:
    if group == "dataset":
        text = (CONF / "dataset" / f"{option}.yaml").read_text()
        if "root: ???" in text:
            return ["dataset.root=/some/recording"]
    return []


def _as_schema(cfg):
    """Resolve every interpolation and build the dataclass instance (type-checks every field)."""
    return schema.to_schema(cfg)


@pytest.mark.parametrize("config_name", sorted(PRIMARY_GROUPS))
def test_primary_config_composes_to_its_schema(config_name: str, tmp_path: Path) -> None:
    cfg = _compose(config_name, [], tmp_path)
    obj = _as_schema(cfg)
    expected = {"pipeline": schema.PipelineConfig, "table2": schema.Table2Config}[config_name]
    assert isinstance(obj, expected)
    assert obj.anfis.mf_type.value == "gaussmf"
    assert obj.anfis.n_mfs == 4
    assert obj.anfis.order is schema.ConsequentOrder.linear
    assert obj.trainer.method is schema.TrainingMethod("hybrid") and obj.trainer.is_hybrid
    assert obj.fusion.train_fraction == pytest.approx(0.7)
    assert obj.dataset.source is schema.DatasetSource.synth
    assert Path(obj.paths.cache_dir).is_absolute()


def _group_cases() -> list[tuple[str, str, str]]:
    """Each option of each group once, with the first primary config that has the group."""
    cases = []
    for group in dict.fromkeys(g for groups in PRIMARY_GROUPS.values() for g in groups):
        config_name = next(c for c, groups in PRIMARY_GROUPS.items() if group in groups)
        cases += [(config_name, group, option) for option in _options(group)]
    return cases


@pytest.mark.parametrize(("config_name", "group", "option"), _group_cases(), ids=lambda v: str(v))
def test_every_group_option_composes(
    config_name: str, group: str, option: str, tmp_path: Path
) -> None:
    cfg = _compose(config_name, [f"{group}={option}", *_needs_root(group, option)], tmp_path)
    obj = _as_schema(cfg)
    assert isinstance(getattr(obj, group), schema.GROUP_SCHEMAS[group])


def test_every_group_file_extends_its_schema() -> None:
    for group in schema.GROUP_SCHEMAS:
        for option in _options(group):
            defaults = OmegaConf.load(CONF / group / f"{option}.yaml").get("defaults")
            base = f"base_vo_{option}" if group == "vo" else f"base_{group}"
            assert defaults and defaults[0] == base, f"{group}/{option}.yaml"


def test_every_group_of_the_config_folder_has_a_schema() -> None:
    folders = {p.name for p in CONF.iterdir() if p.is_dir() and any(p.glob("*.yaml"))}
    assert folders - {"experiment", "hydra", "robot_routes"} == set(schema.GROUP_SCHEMAS)


@pytest.mark.parametrize("backend", sorted(schema.VO_SCHEMAS))
def test_vo_options_schema_is_the_backends_options_dataclass(backend: str, tmp_path: Path) -> None:
    import dataclasses

    from vo.reconstruct import backend_options

    obj = _as_schema(_compose("pipeline", [f"vo={backend}"], tmp_path))
    assert obj.vo.backend.value == backend
    library = backend_options(backend)  # the library's defaults
    assert schema.plain_fields(obj.vo.options) == dataclasses.asdict(library)
    assert schema.vo_backend_options(obj.vo) == library


def test_a_vo_option_override_is_typed_and_reaches_the_backend(tmp_path: Path) -> None:
    obj = _as_schema(_compose("pipeline", ["vo.options.grid_cell_px=12"], tmp_path))
    assert schema.vo_backend_options(obj.vo).grid_cell_px == 12
    obj = _as_schema(_compose("pipeline", ["vo=colmap", "vo.options.mapper=global"], tmp_path))
    assert schema.vo_backend_options(obj.vo).mapper == "global"
    with pytest.raises((ConfigCompositionException, ValidationError)):
        _compose("pipeline", ["vo=colmap", "vo.options.mapper=sideways"], tmp_path)
    with pytest.raises((ConfigCompositionException, ValidationError)):
        _compose("pipeline", ["vo.options.grid_cell_px=fine"], tmp_path)


def test_a_backend_set_against_its_group_names_the_group(tmp_path: Path) -> None:
    with pytest.raises(schema.ConfigError, match="vo=colmap"):
        _as_schema(_compose("pipeline", ["vo.backend=colmap"], tmp_path))


def test_synth_settings_are_the_generators_fields_but_the_ones_set_elsewhere(
    tmp_path: Path,
) -> None:
    import dataclasses

    from vo.synth import DriveConfig

    obj = _as_schema(_compose("pipeline", ["dataset.synth.gps_rate_hz=5"], tmp_path))
    fields = {f.name for f in dataclasses.fields(DriveConfig)}
    twin = set(schema.plain_fields(obj.dataset.synth))
    assert fields - twin == {"frames", "seed", "magnets", "tyre_diameter_m", "slip"}
    settings = schema.synth_settings(obj.dataset, obj.signals)
    assert settings == {"magnets": 8, "tyre_diameter_m": 0.632, "slip": 0.0, "gps_rate_hz": 5.0}


def test_trainer_method_is_a_closed_choice_from_the_library() -> None:
    from anfis_torch import training_methods

    assert [m.value for m in schema.TrainingMethod] == training_methods()


def test_every_experiment_is_composed_by_a_test() -> None:
    assert sorted(set(itertools.chain(*EXPERIMENTS.values()))) == _options("experiment")


@pytest.mark.parametrize(
    ("config_name", "experiment"),
    [(c, e) for c, names in EXPERIMENTS.items() for e in names],
    ids=lambda v: str(v),
)
def test_every_experiment_composes(config_name: str, experiment: str, tmp_path: Path) -> None:
    obj = _as_schema(_compose(config_name, [f"experiment={experiment}"], tmp_path))
    if experiment.startswith("paper_"):
        assert obj.dataset.frames == 13900
        assert obj.trainer.epochs == 100
        assert obj.anfis.mf_type.value == "gaussmf" and obj.anfis.n_mfs == 4


def test_paper_fusion_names_the_system_as_the_paper(tmp_path: Path) -> None:
    obj = _as_schema(_compose("pipeline", ["experiment=paper_fusion"], tmp_path))
    assert obj.anfis.input_names == [
        "ORBSLAM2_Rotation",
        "ORBSLAM2_Translation",
        "TACHOMETER_Translation",
    ]
    assert obj.anfis.mf_names[0] == ["minimal", "moderate", "pronounced", "extreme"]
    assert obj.anfis.mf_names[1] == ["short", "close", "medium", "long"]
    assert obj.anfis.mf_names[2] == ["slow", "intermediate", "quick", "fast"]
    assert obj.anfis.output_name == "Corrected_ORBSLAM2_Translation"


def test_every_launcher_file_is_composed_by_a_test() -> None:
    assert set(_options("hydra/launcher")) <= set(LAUNCHERS)


@pytest.mark.parametrize("launcher", sorted(LAUNCHERS))
def test_every_launcher_composes(launcher: str, tmp_path: Path) -> None:
    cfg = _compose("table2", [f"hydra/launcher={launcher}"], tmp_path)
    target = cfg.hydra.launcher._target_
    assert target.endswith(LAUNCHERS[launcher])
    assert get_class(target) is not None  # the plugin is installed and importable


def test_submitit_launcher_is_configured_for_a_cluster(tmp_path: Path) -> None:
    cfg = _compose("table2", ["hydra/launcher=slurm", "hydra.launcher.partition=cpu"], tmp_path)
    assert cfg.hydra.launcher.partition == "cpu"
    assert cfg.hydra.launcher.cpus_per_task >= 1
    assert cfg.hydra.launcher.timeout_min > 0


def test_table2_sweeps_the_papers_mf_types_times_three_and_four(tmp_path: Path) -> None:
    cfg = _compose("table2", [], tmp_path)
    assert cfg.hydra.mode.name == "MULTIRUN"
    assert cfg.hydra.launcher._target_.endswith("JoblibLauncher")
    params = cfg.hydra.sweeper.params
    parsed = OverridesParser.create().parse_overrides(
        [f"{key}={value}" for key, value in params.items()]
    )
    values = {o.key_or_group: list(o.sweep_iterator()) for o in parsed}
    assert values["anfis.mf_type"] == list(schema.PAPER_MF_TYPES)
    assert len(values["anfis.mf_type"]) == 8 and set(values["anfis.mf_type"]) <= set(MF_TYPES)
    assert values["anfis.n_mfs"] == [4, 3]  # the largest rule base first
    assert list(params) == ["anfis.n_mfs", "anfis.mf_type"]  # MF count outer: 4-MF jobs first
    assert "now:" not in OmegaConf.to_container(cfg.hydra.sweep)["dir"]


def test_the_sweep_group_sets_the_sweepers_values(tmp_path: Path) -> None:
    cfg = _compose("table2", ["sweep.mf_types=[gbellmf,trimf]", "sweep.n_mfs=[2]"], tmp_path)
    params = cfg.hydra.sweeper.params
    parsed = OverridesParser.create().parse_overrides(
        [f"{key}={value}" for key, value in params.items()]
    )
    values = {
        o.key_or_group: list(o.sweep_iterator()) if o.is_sweep_override() else o.value()
        for o in parsed
    }
    assert values == {"anfis.mf_type": ["gbellmf", "trimf"], "anfis.n_mfs": 2}
    with pytest.raises((ConfigCompositionException, ValidationError)):
        _compose("table2", ["sweep.mf_types=[foomf]"], tmp_path)


def test_mf_type_choices_are_the_registry() -> None:
    assert sorted(m.value for m in schema.MFTypeName) == sorted(MF_TYPES)


@pytest.mark.parametrize(
    "override",
    [
        "anfis.n_mf=4",
        "anfis.n_mfs=four",
        "anfis.mf_type=foomf",
        "trainer.epoch=3",
        "vo.backend=orb",
        "anfis.signals=[omega_vo,speed,v_tacho]",
        "fusion.gps_steps=doppler",
        "trainer.method=foo",
        "trainer.lr=0.1",  # one name for the step: trainer.step_size
        "seed=1",  # nothing read a top-level seed; the seeds are in their groups
        "trainer.ridge=true",
        "vo.options.foo=1",
        "dataset.synth.bar=1",
        "fusion.scale_window.window=3",
    ],
)
def test_wrong_key_or_type_fails_at_composition(override: str, tmp_path: Path) -> None:
    with pytest.raises((ConfigCompositionException, ConfigKeyError, ValidationError)):
        _compose("pipeline", [override], tmp_path)


def test_capture_dataset_requires_its_root(tmp_path: Path) -> None:
    cfg = _compose("pipeline", ["dataset=capture"], tmp_path)
    with pytest.raises(schema.ConfigError, match="dataset.root"):
        _as_schema(cfg)


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("anfis.n_mfs=1", "anfis.n_mfs"),
        ("fusion.train_fraction=1.5", "fusion.train_fraction"),
        ("trainer.epochs=0", "trainer.epochs"),
        ("signals.min_step_fraction=1.5", "signals.min_step_fraction"),
        ("signals.scale_window_s=0", "signals.scale_window_s"),
        ("anfis.signals=[omega_vo,v_tacho]", "anfis.input_names"),
        ("anfis.signals=[v_vo,v_vo,v_tacho]", "anfis.signals"),
        ("trainer.ridge=often", "trainer.ridge"),
        ("trainer.ridge=-1", "trainer.ridge"),
        ("trainer.check_fraction=0", "trainer.ridge"),
        ("anfis=paper", None),
    ],
)
def test_out_of_range_values_name_their_field(override: str, field, tmp_path: Path) -> None:
    overrides = [override] + (["anfis.n_mfs=3"] if field is None else [])
    with pytest.raises(schema.ConfigError, match=field or "anfis.mf_names"):
        _as_schema(_compose("pipeline", overrides, tmp_path))


@pytest.mark.parametrize(
    ("config_name", "override", "words"),
    [
        ("pipeline", "+trainer.epochz=5", "trainer.epochz: not a field of TrainerConfig"),
        ("pipeline", "+anfis.foo=1", "anfis.foo: not a field of AnfisConfig"),
        ("table2", "+foo=1", "foo: not a field of Table2Config"),
        ("pipeline", "++cv.folds=3", "cv: not a field of PipelineConfig"),
        ("pipeline", "trainer.step_size=-1", "trainer.step_size: must be > 0"),
        ("pipeline", "trainer.step_size=inf", "trainer.step_size: must be a finite number > 0"),
        ("pipeline", "trainer.error_goal=nan", "trainer.error_goal: must be a finite number"),
        ("pipeline", "trainer.threads=0", "trainer.threads: must be >= 1"),
        ("pipeline", "+vo.options.foo=1", "vo.options.foo: not a field of OpenCVOptionsConfig"),
        ("pipeline", "vo.options.grid_cell_px=0", "vo.options"),
        ("pipeline", "+dataset.synth.bar=1", "dataset.synth.bar: not a field of SynthConfig"),
        ("pipeline", "dataset.synth.fps=-1", "dataset.synth / signals: "),
        ("pipeline", "+fusion.scale_window.window=3", "fusion.scale_window.window: not a field"),
        ("pipeline", "fusion.scale_window.interval=0", "fusion.scale_window.interval: must be"),
        ("pipeline", "anfis.n_mfs=40", "64,000 rules have 256,000 consequents"),
        ("table2", "anfis.n_mfs=50", "125,000 rules, more than the limit of 100,000"),
    ],
)
def test_wrong_override_fails_before_the_run_naming_the_field(
    config_name: str, override: str, words: str, tmp_path: Path
) -> None:
    # bounds: keys are schema fields; trainer options as anfis_torch.check_training_options;
    # rules <= 100,000 (MAX_RULES); consequents <= the training steps of a generated drive
    cfg = _compose(config_name, [override], tmp_path)
    with pytest.raises(schema.ConfigError, match=re.escape(words)):
        _as_schema(cfg)


def test_pipeline_run_validates_before_generating_a_drive(tmp_path: Path, monkeypatch) -> None:
    from experiments import pipeline

    obj = _as_schema(_compose("pipeline", ["experiment=tiny"], tmp_path))
    obj.trainer.step_size = -1.0  # set after composition, as a script calling run() might
    called = []
    monkeypatch.setattr(pipeline, "prepare_drive", lambda *a, **k: called.append(1))
    with pytest.raises(schema.ConfigError, match=r"trainer.step_size: must be > 0"):
        pipeline.run(obj, output_dir=tmp_path)
    assert called == []
