"""`python -m experiments.robot`: the indoor robot system of the robot paper, in simulation.

For each planned route (two by default, like the paper's Fig. 9): plan on the room's grid map,
drive the simulated TurtleBot3-like robot with the P-D follower on its estimated pose, render
the room for its camera along the true path into a capture-format recording, reconstruct it
with the project's monocular VO, fuse (scale compensation, Eqs. 7-12), and compare the rough
and fused estimates with the truth every 36 cm. The same route is also driven on the other
pose sources of `compare_control_with` (no rendering) to show how localisation quality shows
in route following.

Writes into the Hydra run directory: `robot_<route>.png` per route and `fig9_routes.png`
(both routes side by side), `<route>_{true,rough,fused}.tum` trajectories, and `metrics.json`
(atomically). Prints the table of errors. `--config-name robot_tiny` is the CI-sized run.
Renderings + VO are cached under `paths.cache_dir/robot` (key: the true camera poses and
times, room, camera, VO settings and the renderer / VO source), so reruns that change only the
fusion or evaluation settings skip them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import hydra
import numpy as np
from omegaconf import DictConfig, OmegaConf

from experiments._outputs import save_figure, save_json
from experiments.config import (
    CONFIG_PATH,
    ControlConfig,
    RobotConfig,
    RoomConfig,
    RouteConfig,
    VoModelConfig,
    changed_fields,
    to_schema,
    validate,
    vo_backend_options,
)
from vo.robot import (
    CameraSpec,
    DriveGeometry,
    EncoderSpec,
    GyroSpec,
    HeadingSource,
    PDGains,
    PoseSource,
    RobotSpec,
    ScaleSettings,
    ScaleVariant,
    SlipSpec,
    VoModelSpec,
    dead_reckoning,
    fuse_poses,
    plan_route,
    poses_every,
    rough_at_times,
    simulate_run,
)
from vo.robot.evaluate import plot_run, position_errors, route_following
from vo.robot.indoor import RoomSpec, boxes_from_lists, build_room, write_capture
from vo.robot.kinematics import odometer_m
from vo.robot.sensors import DEG, vo_model_poses

if TYPE_CHECKING:
    from vo.datasets import Sequence
    from vo.reconstruct import VoTrajectory

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------- config -> library arguments


def robot_spec(cfg: RobotConfig) -> RobotSpec:
    """The library's robot description from the config."""
    s, p, d = cfg.sensors, cfg.plant, cfg.drive
    return RobotSpec(
        geometry=DriveGeometry(d.wheel_radius_m, d.track_m, d.ticks_per_rev),
        slip=SlipSpec(
            p.slip_mean_ratio,
            p.slip_std_ratio,
            p.slip_tau_s,
            p.slip_turn_ratio_per_rad_s,
            p.radius_scale_left,
            p.radius_scale_right,
        ),
        encoder=EncoderSpec(s.encoder_rate_hz, s.encoder_phase_s),
        gyro=GyroSpec(
            s.gyro_rate_hz,
            s.gyro_phase_s,
            s.gyro_noise_deg_s_sqrt_hz * DEG,
            s.gyro_bias_deg_s * DEG,
            s.gyro_bias_walk_deg_s_sqrt_s * DEG,
        ),
        camera=CameraSpec(
            s.camera_rate_hz,
            s.camera_phase_s,
            s.width,
            s.height,
            s.fx,
            s.fy,
            s.cx,
            s.cy,
            s.camera_height_m,
            s.camera_forward_m,
            s.camera_pitch_deg * DEG,
        ),
        max_wheel_rad_s=d.max_wheel_rad_s,
        heading_source=HeadingSource(d.heading_source),
    )


def pd_gains(c: ControlConfig) -> PDGains:
    """The follower's gains from the config."""
    return PDGains(
        c.kp,
        c.kd,
        c.speed_m_s,
        c.max_yaw_rate_rad_s,
        c.lookahead_m,
        c.slow_down_rad,
        c.min_speed_fraction,
        c.goal_tolerance_m,
    )


def vo_model_spec(c: VoModelConfig) -> VoModelSpec:
    """The VO measurement model from the config."""
    return VoModelSpec(c.scale, c.scale_walk_per_sqrt_m, c.noise_m, c.yaw_walk_deg_per_sqrt_m * DEG)


def room_spec(c: RoomConfig) -> RoomSpec:
    """The room from the config."""
    return RoomSpec(c.width_m, c.depth_m, c.wall_height_m, boxes_from_lists(c.boxes), c.seed)


# ---------------------------------------------------------------- one route


def _recording_key(cfg: RobotConfig, name: str, log: Any, robot: RobotSpec) -> str:
    """Stage key of a route's rendered recording and its VO: poses, times, room, camera, VO, code.

    The code digest covers the renderer, the recording writer and the VO backend, with every
    project module they import (:func:`vo.artifacts.code_digest`).
    """
    from vo.artifacts import code_digest, stage_key
    from vo.reconstruct import BACKENDS

    poses = hashlib.sha256()
    for array in (log.camera_times_s, log.T_world_cam):
        poses.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
    backend = cfg.vo.backend.value
    inputs = {
        "route": name,
        "poses": poses.hexdigest(),
        "room": OmegaConf.to_container(OmegaConf.structured(cfg.room)),
        "camera": dataclasses.asdict(robot.camera),
    }
    options = {
        "vo": backend,
        "vo_options": changed_fields(cfg.vo.options, type(vo_backend_options(cfg.vo))),
    }
    code = code_digest("vo.robot.indoor", BACKENDS[backend][0])
    return stage_key("robot recording", inputs, options, code=code)


def _reconstruct(seq: Sequence, cfg: RobotConfig) -> VoTrajectory:
    """The recording's VO by the configured backend (cached under ``paths.cache_dir/vo``)."""
    from vo.reconstruct import reconstruct

    return reconstruct(
        seq,
        backend=cfg.vo.backend.value,
        options=vo_backend_options(cfg.vo, progress=cfg.progress),
        cache=cfg.vo.cache,
        cache_dir=Path(cfg.paths.cache_dir) / "vo",
    )


def _camera_trajectory(
    cfg: RobotConfig,
    name: str,
    log: Any,
    robot: RobotSpec,
    scene_factory: Any,
    out_dir: Path,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """VO poses (C, 4, 4) and validity (C,) for a run's frames, and facts about the VO run.

    Rendering and VO results are cached under ``paths.cache_dir/robot`` (when ``vo.cache``),
    keyed by `_recording_key`, so a rerun with other fusion or evaluation settings reuses them.
    """
    if not cfg.render:
        rng = np.random.default_rng(seed + 7919)
        T_vo = vo_model_poses(log.T_world_cam, vo_model_spec(cfg.vo_model), rng)
        return T_vo, np.ones(len(T_vo), bool), {"source": "model"}
    from vo import open_sequence

    cache_file = (
        Path(cfg.paths.cache_dir) / "robot" / f"{_recording_key(cfg, name, log, robot)}.npz"
    )
    if cfg.vo.cache and cache_file.is_file():
        with np.load(cache_file, allow_pickle=False) as data:
            facts = json.loads(str(data["facts"]))
            facts["cached"] = str(cache_file)
            return data["T_vo_cam"], data["is_valid"], facts
    odometer = np.interp(
        log.camera_times_s,
        log.encoder_times_s,
        odometer_m(log.ticks_left, log.ticks_right, robot.geometry),
    )
    recording = out_dir / "recordings" / name
    started = time.perf_counter()
    write_capture(
        recording,
        scene_factory(),
        log.camera_times_s,
        log.T_world_cam,
        odometer,
        robot.camera,
        metadata={"generator": "vo.robot", "route": name, "seed": seed},
        show_progress=cfg.progress,
    )
    render_s = time.perf_counter() - started
    seq = open_sequence(recording)
    started = time.perf_counter()
    traj = _reconstruct(seq, cfg)
    vo_s = time.perf_counter() - started
    if not cfg.keep_frames:
        shutil.rmtree(recording / "images", ignore_errors=True)
    facts = {
        "source": cfg.vo.backend.value,
        "recording": str(recording),
        "valid_fraction": float(np.mean(traj.is_valid)),
        "render_s": render_s,
        "vo_s": vo_s,
        "vo_fps": len(traj) / max(vo_s, 1e-9),
    }
    if cfg.vo.cache:
        from vo.artifacts import atomic_path

        with atomic_path(cache_file, make_parents=True) as tmp, tmp.open("wb") as handle:
            np.savez(
                handle,
                T_vo_cam=traj.T_world_cam,
                is_valid=traj.is_valid,
                facts=np.array(json.dumps(facts)),
            )
    return traj.T_world_cam, traj.is_valid, facts


def run_route(
    cfg: RobotConfig, route_cfg: RouteConfig, index: int, scene_factory: Any, out_dir: Path
) -> dict[str, Any]:
    """Plan, drive, reconstruct, fuse and evaluate one route; returns its metrics."""
    robot = robot_spec(cfg)
    grid = room_spec(cfg.room).grid(cfg.room.cell_m)
    route = plan_route(
        grid, np.asarray(route_cfg.waypoints, float), robot_radius_m=cfg.control.robot_radius_m
    )
    seed = cfg.seed * 1000 + index
    sim = _simulation_args(cfg, robot, seed)
    log = simulate_run(route, pose_source=cfg.control.pose_source, show_progress=False, **sim)
    rough = dead_reckoning(
        log.encoder_times_s,
        log.ticks_left,
        log.ticks_right,
        robot.geometry,
        gyro_times_s=log.gyro_times_s,
        gyro_rad_s=log.gyro_rad_s,
        heading_source=robot.heading_source,
        start_pose=tuple(log.true_poses[0]),
    )
    rough_cam = rough_at_times(log.encoder_times_s, rough, log.camera_times_s)
    T_vo, is_valid, vo_facts = _camera_trajectory(
        cfg, route_cfg.name, log, robot, scene_factory, out_dir, seed
    )
    fused = fuse_poses(T_vo, is_valid, rough_cam, robot.camera, sim["scale"])
    true_cam = log.camera_true_poses
    marks = poses_every(cfg.record_every_m, true_cam)

    def errors(estimate: np.ndarray, at: np.ndarray | slice = slice(None)) -> dict[str, float]:
        return position_errors(estimate[at, :2], true_cam[at, :2]).as_dict()

    def fused_with(variant: ScaleVariant) -> np.ndarray:
        scale = ScaleSettings(cfg.scale.interval_frames, cfg.scale.moving_factor, variant)
        return fuse_poses(T_vo, is_valid, rough_cam, robot.camera, scale)

    result: dict[str, Any] = {
        "route_xz_m": route.tolist(),
        "frames": int(len(true_cam)),
        "duration_s": float(log.times_s[-1]),
        "is_goal_reached": bool(log.is_goal_reached),
        "control_pose_source": PoseSource(cfg.control.pose_source).value,
        "scale_variant": ScaleVariant(cfg.scale.variant).value,
        "records": int(len(marks)),
        "rough": errors(rough_cam, marks),
        "fused": errors(fused, marks),
        "rough_all_frames": errors(rough_cam),
        "fused_all_frames": errors(fused),
        "fused_by_variant": {v.value: errors(fused_with(v), marks) for v in ScaleVariant},
        "following": route_following(log.true_poses[:, :2], route).as_dict(),
        "vo": vo_facts,
    }
    result["following_with"] = _following_with(cfg, route, sim)
    _write_trajectories(out_dir, route_cfg.name, log.camera_times_s, true_cam, rough_cam, fused)
    result["_plot"] = {
        "grid": grid,
        "paths": {
            "planned route": route,
            "true path": log.true_poses[:, :2],
            "rough (encoders + gyro)": rough_cam[marks, :2],
            "fused (VO + scale compensation)": fused[marks, :2],
        },
    }
    return result


def _simulation_args(cfg: RobotConfig, robot: RobotSpec, seed: int) -> dict[str, Any]:
    """The keyword arguments of `simulate_run` but the route and the pose source."""
    return {
        "robot": robot,
        "gains": pd_gains(cfg.control),
        "vo_model": vo_model_spec(cfg.vo_model),
        "scale": ScaleSettings(
            cfg.scale.interval_frames, cfg.scale.moving_factor, cfg.scale.variant
        ),
        "physics_rate_hz": cfg.control.physics_rate_hz,
        "control_rate_hz": cfg.control.control_rate_hz,
        "max_time_s": cfg.control.max_time_s,
        "seed": seed,
    }


def _following_with(
    cfg: RobotConfig, route: np.ndarray, sim: dict[str, Any]
) -> dict[str, dict[str, float]]:
    """Route-following errors of the same route driven on each other pose source (no rendering)."""
    comparisons = {}
    for other in cfg.compare_control_with:
        other = PoseSource(other)
        if other is PoseSource(cfg.control.pose_source):
            continue
        other_log = simulate_run(route, pose_source=other, **sim)
        comparisons[other.value] = route_following(other_log.true_poses[:, :2], route).as_dict()
    return comparisons


def _write_trajectories(
    out_dir: Path,
    name: str,
    times_s: np.ndarray,
    true_cam: np.ndarray,
    rough_cam: np.ndarray,
    fused: np.ndarray,
) -> None:
    """``<route>_{true,rough,fused}.tum``: the camera's (x, y) per frame, metres."""
    from vo.metrics import write_tum

    for label, poses in (("true", true_cam), ("rough", rough_cam), ("fused", fused)):
        write_tum(out_dir / f"{name}_{label}.tum", times_s, poses[:, :2])


# ---------------------------------------------------------------- outputs


def robot_table(results: dict[str, dict[str, Any]]) -> str:
    """The table of position errors (rough vs fused, at the 36 cm records) and route following.

    ``f.<variant>`` rows are the fused estimate with the other scale variant (Eqs. 11-12 per
    axis, or norm based); the right-hand columns give the route-following error of the true
    path when the robot drove on each pose source.
    """
    head = (
        f"{'route':<10} {'estimate':<8} {'mean (m)':>9} {'max (m)':>9} {'final (m)':>9}"
        f"   {'control':<7} {'follow mean':>11} {'follow max':>10} {'goal (m)':>8}"
    )
    lines = [head, "-" * len(head)]
    for name, r in results.items():
        follow = {r["control_pose_source"]: r["following"], **r["following_with"]}
        rows = [("rough", r["rough"]), ("fused", r["fused"])]
        rows += [
            (f"f.{variant}", errors)
            for variant, errors in r.get("fused_by_variant", {}).items()
            if variant != r.get("scale_variant")
        ]
        extra = list(follow.items())
        for k in range(max(len(rows), len(extra))):
            left = (
                " " * 48
                if k >= len(rows)
                else (
                    f"{name if k == 0 else '':<10} {rows[k][0]:<8} {rows[k][1]['mean_m']:>9.3f} "
                    f"{rows[k][1]['max_m']:>9.3f} {rows[k][1]['final_m']:>9.3f}"
                )
            )
            right = ""
            if k < len(extra):
                src, f = extra[k]
                right = f"   {src:<7} {f['mean_m']:>11.3f} {f['max_m']:>10.3f} {f['goal_m']:>8.3f}"
            lines.append(left + right)
    return "\n".join(lines)


def run_bag(cfg: RobotConfig, out_dir: Path) -> dict[str, Any]:
    """A recorded run from a ROS bag: VO on its frames, scale compensation on its wheel.

    The bag's wheel gives a distance, not a 2-D rough pose, so the scale is the norm variant of
    Eqs. 7-12 (`vo.fusion.scale_compensation`). Writes ``bag_fused.tum`` and ``metrics.json``
    (with the ATE against the bag's ground truth where it has one, SE(3)-aligned).
    """
    from vo import open_sequence
    from vo.datasets import BagTopics
    from vo.fusion import scale_compensation
    from vo.metrics import ate, path_length, write_tum
    from vo.sensors.gps import interpolate_to_times
    from vo.sensors.wheel import distance_at_times

    b = cfg.bag
    if b.path is None:
        raise ValueError("bag.path: run_bag needs a bag")
    topics = BagTopics(
        image=b.image,
        camera_info=b.camera_info,
        wheel=b.wheel,
        gps=None,
        wheel_joint=b.wheel_joint,
        wheel_radius_m=b.wheel_radius_m,
    )
    seq = open_sequence(
        Path(hydra.utils.to_absolute_path(b.path)),
        bag_topics=topics,
        cache_dir=Path(cfg.paths.cache_dir) / "rosbag",
    )
    traj = _reconstruct(seq, cfg)
    wheel_m = distance_at_times(seq.times_s, seq.wheel.times_s, seq.wheel.distance_m)
    fused = scale_compensation(
        traj.positions_xz,
        wheel_m - wheel_m[0],
        interval=cfg.scale.interval_frames,
        moving_factor=cfg.scale.moving_factor,
        variant="norm",
    )
    write_tum(out_dir / "bag_fused.tum", seq.times_s, fused)
    result: dict[str, Any] = {
        "bag": str(b.path),
        "frames": len(seq),
        "vo_valid_fraction": float(np.mean(traj.is_valid)),
        "wheel_distance_m": float(wheel_m[-1] - wheel_m[0]),
        # between the first and the last frame the VO tracked (the route holds outside them)
        "wheel_distance_tracked_m": float(np.ptp(wheel_m[traj.is_valid])),
        "fused_length_m": path_length(fused),
    }
    gt = seq.exact_ground_truth or seq.ground_truth
    if gt is not None:
        ref = interpolate_to_times(seq.times_s, gt.times_s, gt.xz_m, what="ground truth")
        result["fused_ate_m"] = ate(seq.times_s, fused, ref, align="se3").rmse_m
    save_json(out_dir / "metrics.json", {"bag": result})
    return {"bag": result}


def run_robot(cfg: RobotConfig) -> dict[str, Any]:
    """Run every route of the config and write the outputs into ``cfg.paths.output_dir``."""
    validate(cfg)
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if cfg.bag.path is not None:
        return run_bag(cfg, out_dir)
    scenes: list[Any] = []

    def scene_factory() -> Any:  # the room is built once, and only when a route renders
        if not scenes:
            scenes.append(build_room(room_spec(cfg.room), texture_px=cfg.room.texture_px))
        return scenes[0]

    results: dict[str, dict[str, Any]] = {}
    plots: dict[str, dict[str, Any]] = {}
    for index, route_cfg in enumerate(cfg.routes):
        logger.info("route %s: planning, driving, rendering, VO, fusion", route_cfg.name)
        r = run_route(cfg, route_cfg, index, scene_factory, out_dir)
        plots[route_cfg.name] = r.pop("_plot")
        results[route_cfg.name] = r
    if cfg.plots:
        from matplotlib.figure import Figure

        for name, p in plots.items():
            save_figure(
                plot_run(p["grid"], p["paths"], title=f"route {name}"),
                out_dir / f"robot_{name}.png",
            )
        fig = Figure(figsize=(6.0 * len(plots), 5.2), layout="constrained")
        axes = fig.subplots(1, len(plots), squeeze=False)[0]
        for ax, (name, p) in zip(axes, plots.items(), strict=True):
            plot_run(p["grid"], p["paths"], title=f"route {name}", ax=ax)
        save_figure(fig, out_dir / "fig9_routes.png")
    metrics = {
        "routes": results,
        "summary": {
            key: float(np.mean([r[key]["mean_m"] for r in results.values()]))
            for key in ("rough", "fused")
        },
        "config": OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True, enum_to_str=True),
    }
    save_json(out_dir / "metrics.json", metrics)
    return metrics


@hydra.main(version_base=None, config_path=CONFIG_PATH, config_name="robot")
def main(dcfg: DictConfig) -> None:
    """Hydra entry point: compose, check, run, print the table."""
    cfg: RobotConfig = to_schema(dcfg)  # type: ignore[assignment]
    metrics = run_robot(cfg)
    if "bag" in metrics:
        print(json.dumps(metrics["bag"], indent=2))  # the recorded run's numbers, for the user
    else:
        print(robot_table(metrics["routes"]))  # the job's result table, for the user
    print(f"outputs: {cfg.paths.output_dir}")


if __name__ == "__main__":
    main()
