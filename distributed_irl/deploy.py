"""A trained policy outside the simulator: ONNX export and `Navigator`, one robot's control step.

`export_onnx` writes the deterministic policy (observation -> tanh of the Gaussian mean) as a
plain ONNX graph (Gemm and Relu layers, then Tanh; with a neighbour observation the attention
pooling of `nets.encoder` in front, in MatMul, Softmax and ReduceSum), with everything a robot
needs to rebuild its observation in the file's metadata: the feature constants, the observation
(`observation`, `num_neighbours`), the env's action scaling and the frame period
the features were computed at. `Navigator` turns what a robot perceives (its pose, its goal, the
people around it) into a command (forward speed, heading rate), computing the observation with the
env's own `risk_features` and `neighbour_observation`. Its ONNX path needs numpy and onnxruntime
only: no torch, no Ray.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from distributed_irl.config import EnvConfig, ExperimentConfig, FeaturesConfig, config_to_dict
from distributed_irl.features.neighbours import (
    ABSENT_SCORE,
    NEIGHBOUR_DIM,
    OWN_DIM,
    ObservationLayout,
    neighbour_observation,
)
from distributed_irl.features.risk import feature_dim, risk_features

METADATA_KEY = "distributed_irl"
"""The ONNX metadata entry holding the JSON of `DeployConstants` (and where the policy came from)."""
INPUT_NAME = "features"
OUTPUT_NAME = "action"


@dataclasses.dataclass(frozen=True)
class DeployConstants:
    """What turns perception into features and an action into a command, as the policy was trained."""

    features: FeaturesConfig
    max_speed_mps: float
    """Action 0 in [-1, 1] maps linearly to a forward speed in [0, max_speed_mps]."""
    max_heading_rate_rad_s: float
    """Action 1 in [-1, 1] maps linearly to a heading rate in [-max, +max]."""
    dt_s: float
    """Seconds between two control steps: the frame period of the training data (features use it)."""
    observation: str = "risk"
    """What the policy observes (`env.observation`); files written before the key read as risk."""
    num_neighbours: int = 6
    """The neighbour observation's k (`env.num_neighbours`), unread for the risk features alone."""

    @classmethod
    def from_config(cls, cfg: ExperimentConfig) -> DeployConstants:
        env: EnvConfig = cfg.env
        scaling = (env.max_speed_mps, env.max_heading_rate_rad_s, 1.0 / cfg.data.fps)
        return cls(cfg.features, *scaling, env.observation, env.num_neighbours)

    @property
    def layout(self) -> ObservationLayout:
        return ObservationLayout.of(self.observation, self.num_neighbours, feature_dim(self.features))

    def to_json(self, **provenance: Any) -> str:
        return json.dumps({**config_to_dict(self), **provenance}, sort_keys=True)

    @classmethod
    def from_json(cls, text: str, source: str) -> DeployConstants:
        try:
            data = json.loads(text)
            fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data["features"].items()}
            features = FeaturesConfig(**fields)
            speed, rate, dt = (float(data[key]) for key in ("max_speed_mps", "max_heading_rate_rad_s", "dt_s"))
            observation, neighbours = str(data.get("observation", "risk")), int(data.get("num_neighbours", 6))
            return cls(features, speed, rate, dt, observation, neighbours)
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{source}: its {METADATA_KEY} metadata is not this project's ({exc})") from None


class Command(NamedTuple):
    """One control step's output, in the robot's units."""

    speed_mps: float
    heading_rate_rad_s: float


def _require(module: str) -> Any:
    """Import an optional dependency of the deploy path, or say how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError:
        raise ModuleNotFoundError(f"{module} is not installed: pip install -e '.[deploy]'") from None


def _layers(state: Mapping[str, Any], prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight (out, in), bias (out,)) of each Linear under `prefix` (`encoder.embed.`), in order."""
    indices = sorted(
        int(name[len(prefix) :].split(".")[0]) for name in state if name.startswith(prefix) and name.endswith(".weight")
    )
    return [
        (np.asarray(state[f"{prefix}{i}.weight"], np.float32), np.asarray(state[f"{prefix}{i}.bias"], np.float32))
        for i in indices
    ]


class _Graph:
    """ONNX nodes and initialisers under construction, each output named afresh."""

    def __init__(self) -> None:
        from onnx import helper, numpy_helper

        self.helper, self.numpy_helper = helper, numpy_helper
        self.nodes: list[Any] = []
        self.weights: list[Any] = []
        self.count = 0

    def constant(self, value: Any, dtype: Any = np.int64) -> str:
        name = f"c{len(self.weights)}"
        self.weights.append(self.numpy_helper.from_array(np.asarray(value, dtype), name))
        return name

    def op(self, kind: str, *inputs: str, **attributes: Any) -> str:
        self.count += 1
        out = f"t{self.count}"
        self.nodes.append(self.helper.make_node(kind, list(inputs), [out], **attributes))
        return out

    def slice(self, x: str, start: int, end: int, axis: int) -> str:
        return self.op("Slice", x, self.constant([start]), self.constant([end]), self.constant([axis]))

    def dense(self, x: str, layers: list[tuple[np.ndarray, np.ndarray]], relu_last: bool) -> str:
        """x @ W^T + b per layer (any leading axes), ReLU between them and, with `relu_last`, after the last."""
        for index, (weight, bias) in enumerate(layers):
            x = self.op(
                "Add", self.op("MatMul", x, self.constant(weight.T, np.float32)), self.constant(bias, np.float32)
            )
            if relu_last or index < len(layers) - 1:
                x = self.op("Relu", x)
        return x


def _neighbour_encoder(graph: _Graph, state: Mapping[str, Any], features: str, layout: ObservationLayout) -> str:
    """`nets.encoder.NeighbourEncoder` in ONNX operators: (batch, D) -> (batch, OWN_DIM + H)."""
    start, k = layout.risk_dim, layout.num_neighbours
    own = graph.slice(features, start, start + OWN_DIM, 1)
    neighbours = graph.slice(features, start + OWN_DIM, layout.dim, 1)
    neighbours = graph.op("Reshape", neighbours, graph.constant([-1, k, NEIGHBOUR_DIM]))
    values = graph.slice(neighbours, 0, NEIGHBOUR_DIM - 1, 2)
    present = graph.slice(neighbours, NEIGHBOUR_DIM - 1, NEIGHBOUR_DIM, 2)  # (batch, k, 1)
    across = graph.constant([1, k, 1])
    own_each = graph.op("Expand", graph.op("Unsqueeze", own, graph.constant([1])), across)
    embedding = graph.dense(graph.op("Concat", own_each, values, axis=2), _layers(state, "encoder.embed."), True)
    axis1 = graph.constant([1])
    total = graph.op("ReduceSum", graph.op("Mul", embedding, present), axis1, keepdims=1)
    count = graph.op("Max", graph.op("ReduceSum", present, axis1, keepdims=1), graph.constant([1.0], np.float32))
    mean = graph.op("Expand", graph.op("Div", total, count), across)
    score = graph.dense(graph.op("Concat", embedding, mean, axis=2), _layers(state, "encoder.score."), False)
    is_present = graph.op("Greater", present, graph.constant([0.0], np.float32))
    score = graph.op("Where", is_present, score, graph.constant([ABSENT_SCORE], np.float32))
    weight = graph.op("Mul", graph.op("Softmax", score, axis=1), present)
    pooled = graph.op("ReduceSum", graph.op("Mul", weight, embedding), axis1, keepdims=0)
    if layout.with_risk:
        return graph.op("Concat", graph.slice(features, 0, start, 1), own, pooled, axis=1)
    return graph.op("Concat", own, pooled, axis=1)


def onnx_policy_bytes(state: Mapping[str, Any], metadata: str) -> bytes:
    """The deterministic policy as an ONNX model: the neighbour encoder where the policy has one, Gemm (+ Relu) per
    layer, the mean half of the output, Tanh.

    Args:
        state: the policy's state dict (`TanhGaussianPolicy.state_dict()`, tensors or arrays).
        metadata: stored under `METADATA_KEY`, the JSON of `DeployConstants` (its observation layout is the input's).
    """
    onnx = _require("onnx")
    from onnx import TensorProto, helper, numpy_helper

    layout = DeployConstants.from_json(metadata, "the metadata").layout
    layers = _layers(state, "net.")
    action_dim = layers[-1][0].shape[0] // 2
    graph = _Graph()
    nodes, weights = graph.nodes, graph.weights
    current = INPUT_NAME
    if layout.num_neighbours:
        current = _neighbour_encoder(graph, state, INPUT_NAME, layout)
    for index, (weight, bias) in enumerate(layers):
        weights += [numpy_helper.from_array(weight, f"w{index}"), numpy_helper.from_array(bias, f"b{index}")]
        out = f"h{index}"
        nodes.append(helper.make_node("Gemm", [current, f"w{index}", f"b{index}"], [out], transB=1))
        if index < len(layers) - 1:
            nodes.append(helper.make_node("Relu", [out], [f"{out}_relu"]))
            out = f"{out}_relu"
        current = out
    # The first `action_dim` outputs are the pre-squash mean (`TanhGaussianPolicy.forward` chunks mean, log std).
    for name, value in (("starts", 0), ("ends", action_dim), ("axes", 1)):
        weights.append(numpy_helper.from_array(np.array([value], np.int64), name))
    nodes.append(helper.make_node("Slice", [current, "starts", "ends", "axes"], ["mean"]))
    nodes.append(helper.make_node("Tanh", ["mean"], [OUTPUT_NAME]))
    graph = helper.make_graph(
        nodes,
        "distributed_irl_policy",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", layout.dim])],
        [helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch", action_dim])],
        weights,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="distributed_irl")
    model.ir_version = 8  # readable by onnxruntime releases since 1.10
    helper.set_model_props(model, {METADATA_KEY: metadata})
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())


def export_onnx(run_dir: str | Path, out: str | Path, checkpoint: str | None = None) -> dict[str, Any]:
    """Write a run's deterministic policy (the averaged one where `sac.policy_average` is set) to `out`.

    The file appears whole or not at all. Returns what was written (path, checkpoint, sizes).
    """
    from distributed_irl.runs import checkpoint_folder, load_policy

    out = Path(out)
    if out.suffix != ".onnx":
        raise ValueError(f"--out {out}: must end in .onnx")
    run_dir = Path(run_dir)
    folder = checkpoint_folder(run_dir, checkpoint)
    cfg, policy = load_policy(run_dir, folder)
    constants = DeployConstants.from_config(cfg)
    metadata = constants.to_json(run=str(run_dir.resolve()), checkpoint=folder.name, algo=cfg.train.algo)
    payload = onnx_policy_bytes(policy.state_dict(), metadata)
    out.parent.mkdir(parents=True, exist_ok=True)
    handle, staging = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(payload)
        os.chmod(staging, 0o644)  # mkstemp's 0600 would hide the policy from the robot's own user
        os.replace(staging, out)
    except BaseException:
        Path(staging).unlink(missing_ok=True)
        raise
    return {
        "out": str(out),
        "run": str(run_dir),
        "checkpoint": folder.name,
        "features": constants.layout.dim,
        "actions": 2,
        "bytes": len(payload),
    }


def _onnx_actor(path: Path) -> tuple[Callable[[np.ndarray], np.ndarray], DeployConstants]:
    onnxruntime = _require("onnxruntime")
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = 1  # one robot, one small net: threads only add latency
    options.inter_op_num_threads = 1
    try:
        session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # noqa: BLE001 - onnxruntime raises its own kinds for unreadable files
        raise ValueError(f"{path}: not a readable ONNX model ({str(exc).strip().splitlines()[0][:160]})") from None
    props = session.get_modelmeta().custom_metadata_map
    if METADATA_KEY not in props:
        raise ValueError(f"{path}: no {METADATA_KEY} metadata; export it with `distributed-irl export`")
    constants = DeployConstants.from_json(props[METADATA_KEY], str(path))

    def act(features: np.ndarray) -> np.ndarray:
        return np.asarray(session.run([OUTPUT_NAME], {INPUT_NAME: features})[0])

    return act, constants


class Navigator:
    """One robot's social-navigation controller: perception in, (speed, heading rate) out, one step at a time.

    Call `step` once per `dt_s` seconds (the training data's frame period, 0.04 s for UCY) and hold the
    command until the next call: the features read the robot's speed and turn from its previous
    position and heading, which the navigator keeps. `reset` forgets them (a new start or goal).

    Args:
        act: features (B, F) float32 -> actions (B, 2) in [-1, 1].
        constants: the feature constants and action scaling the policy was trained with.
    """

    def __init__(self, act: Callable[[np.ndarray], np.ndarray], constants: DeployConstants) -> None:
        self._act = act
        self.constants = constants
        self.layout = constants.layout
        self.num_features = self.layout.dim
        self._prev_pos: np.ndarray | None = None
        self._prev_heading = 0.0
        self.last_features = np.zeros(self.num_features, np.float32)
        """The features of the last step (what the env would have observed)."""
        self.last_action = np.zeros(2, np.float32)
        """The policy's normalised action of the last step, in [-1, 1] (what the env would be given)."""

    @classmethod
    def from_onnx(cls, path: str | Path) -> Navigator:
        """From a file written by `export_onnx` (numpy and onnxruntime only)."""
        act, constants = _onnx_actor(Path(path))
        return cls(act, constants)

    @classmethod
    def from_run(cls, run_dir: str | Path, checkpoint: str | None = None) -> Navigator:
        """From a run directory's checkpoint (default: the latest), with torch."""
        import torch

        from distributed_irl.runs import checkpoint_folder, load_policy

        cfg, policy = load_policy(run_dir, checkpoint_folder(Path(run_dir), checkpoint))

        def act(features: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return policy.deterministic(torch.from_numpy(features)).numpy()

        return cls(act, DeployConstants.from_config(cfg))

    def reset(self) -> None:
        self._prev_pos = None

    def step(
        self,
        robot_xy: Any,
        robot_heading: float,
        goal_xy: Any,
        people_xy: Any,
        people_vel: Any,
    ) -> Command:
        """The command for the next `dt_s` seconds: forward speed (m/s) and heading rate (rad/s, CCW).

        The observation is computed as the env computes it (`last_features` keeps it): the risk features, then
        the neighbour block where the policy reads one; this position and heading become the history of the
        next step.

        Args:
            robot_xy: (2,) metres, any fixed world frame (the people and goal in the same one).
            robot_heading: radians, counter-clockwise from +x.
            goal_xy: (2,) metres.
            people_xy: (N, 2) metres, N >= 0.
            people_vel: (N, 2) metres per second.
        """
        pos = np.asarray(robot_xy, np.float64).reshape(1, 2)
        people = np.asarray(people_xy, np.float64).reshape(1, -1, 2)
        velocities = np.asarray(people_vel, np.float64).reshape(1, -1, 2)
        if people.shape != velocities.shape:
            raise ValueError(f"people_xy {people.shape[1:]} and people_vel {velocities.shape[1:]} differ in shape")
        heading = np.array([float(robot_heading)])
        prev_pos = pos if self._prev_pos is None else self._prev_pos
        prev_heading = heading if self._prev_pos is None else np.array([self._prev_heading])
        c = self.constants
        goal = np.asarray(goal_xy, np.float64).reshape(1, 2)
        present = np.ones(people.shape[:2], bool)
        perceived = (pos, prev_pos, heading, prev_heading, goal, people, velocities, present)
        features = risk_features(*perceived, c.features, c.dt_s)
        if self.layout.num_neighbours:
            block = neighbour_observation(*perceived, c.num_neighbours, c.dt_s, c.max_heading_rate_rad_s * c.dt_s)
            features = np.concatenate([features, block], axis=1)
        self._prev_pos, self._prev_heading = pos, float(robot_heading)
        self.last_features = features[0]
        action = np.clip(self._act(features)[0], -1.0, 1.0)
        self.last_action = action
        return Command(float((action[0] + 1.0) * 0.5 * c.max_speed_mps), float(action[1] * c.max_heading_rate_rad_s))
