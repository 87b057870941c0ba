"""memarena's own perturbations of plain LIBERO (suite ``libero-perturb``), NOT the LIBERO-Plus set.

Seven dimensions mirror LIBERO-Plus' categories, each at severities 1-3, implemented here as edits
of the MuJoCo model / state or of the rendered images. A task is
``<dimension>-<severity>/<LIBERO task>``, e.g. ``camera-2/libero_spatial/pick_up_the_black_bowl_...``;
every random draw comes from ``key.rng("perturb/<dimension>")``, so an episode's perturbation is a
pure function of its :class:`~memarena.episode.EpisodeKey` (and differs between episodes).

Dimensions (s = severity 1, 2, 3):
    - ``camera``: the agentview (history) camera moved by 4·s cm in a random direction, turned
      by 4·s degrees about a random axis, its field of view changed by ±4·s degrees.
    - ``robot``: the 7 arm joints of the loaded init state offset by a random vector of norm
      0.1·s rad (LIBERO-Plus' ``MountedPanda{N}`` use norms 0.1-0.5 rad).
    - ``language``: the instruction paraphrased: s=1 verb synonyms, s=2 also a request frame
      ("Could you ...?"), s=3 also a sentence of irrelevant context before it.
    - ``light``: every scene light's diffuse colour (and the headlight) scaled by a factor
      ``exp(±0.3·s)``, its direction turned by 12·s degrees.
    - ``background``: table materials tinted toward a random colour by 0.3·s (s >= 2: the floor as
      well, s = 3: the walls too).
    - ``noise``: sensor noise on every camera image: Gaussian pixel noise of sigma 4·s (of 255) and,
      for s >= 2, a Gaussian blur of sigma 0.75·(s-1) px.
    - ``layout``: every movable object shifted by 1.5·s cm in the table plane and turned by 8·s
      degrees about the vertical before the settle steps let the scene come to rest.

Non-obvious behaviours:
    - ``reset`` rebuilds the MuJoCo model, which discards model edits: camera, light and background
      edits are re-applied after every reset (:meth:`PerturbedLiberoAdapter._on_model`), robot and
      layout edits after every init state is loaded (:meth:`_on_state`).
    - Only the image noise touches the wrist camera; camera edits move the agentview camera alone.
    - A layout or robot edit can, rarely, leave objects touching; the 10 settle steps resolve it
      physically (it is part of the perturbation, not an error).
    - The perturbation's parameters are returned in each frame's ``privileged["perturbation"]``.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
from memarena.adapters.libero import LiberoAdapter

from memarena.cards.libero import CARD
from memarena.episode import EpisodeKey, Frame
from memarena.errors import UsageError

DIMENSIONS = ("camera", "robot", "language", "light", "background", "noise", "layout")
SEVERITIES = (1, 2, 3)
MODEL_DIMENSIONS = ("camera", "light", "background")  # re-applied after every model rebuild
STATE_DIMENSIONS = ("robot", "layout")  # re-applied after every init state
_SYNONYMS = (("pick up", "grab"), ("put", "place"), ("place", "set"), ("open", "pull open"), ("close", "shut"),
             ("turn on", "switch on"), ("push", "slide"), ("both", "each of"))
_FRAMES = ("Could you {}?", "Please {}.", "I need you to {}.", "Your task: {}.")
_CONTEXT = ("The kitchen lights are on.", "Someone left things on the table.", "Take your time.",
            "This is the next step of tidying up.")


def parse_task(name: str) -> tuple[str, int, str]:
    """``"camera-2/libero_spatial/x"`` -> ``("camera", 2, "libero_spatial/x")``."""
    m = re.fullmatch(r"([a-z]+)-(\d)/(.+)", name)
    if not m or m.group(1) not in DIMENSIONS or int(m.group(2)) not in SEVERITIES:
        raise UsageError(f"a libero-perturb task is '<dimension>-<1|2|3>/<LIBERO task>' with dimension in "
                         f"{DIMENSIONS}, got {name!r}")
    return m.group(1), int(m.group(2)), m.group(3)


def _unit(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def _axis_quat(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """(w, x, y, z) quaternion of a rotation by ``angle_rad`` about ``axis``."""
    return np.concatenate([[np.cos(angle_rad / 2)], np.sin(angle_rad / 2) * axis])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _rotate(v: np.ndarray, axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues' rotation of ``v`` about the unit ``axis``."""
    return (v * np.cos(angle_rad) + np.cross(axis, v) * np.sin(angle_rad)
            + axis * np.dot(axis, v) * (1 - np.cos(angle_rad)))


# ---- the seven perturbations: each draws its parameters from rng, applies them, returns them ----
def perturb_camera(model: Any, rng: np.random.Generator, s: int, camera: str = "agentview") -> dict:
    cid = model.camera_name2id(camera)
    shift = _unit(rng) * 0.04 * s
    axis, angle = _unit(rng), np.deg2rad(4.0 * s)
    fovy = float(rng.choice([-1.0, 1.0]) * 4.0 * s)
    model.cam_pos[cid] = model.cam_pos[cid] + shift
    model.cam_quat[cid] = _quat_mul(_axis_quat(axis, angle), model.cam_quat[cid])
    model.cam_fovy[cid] = model.cam_fovy[cid] + fovy
    return {"shift_m": shift.round(4).tolist(), "turn_deg": 4.0 * s, "fovy_delta_deg": fovy}


def perturb_light(model: Any, rng: np.random.Generator, s: int) -> dict:
    factor = float(np.exp(rng.choice([-1.0, 1.0]) * 0.3 * s))
    angle = np.deg2rad(12.0 * s)
    for i in range(model.nlight):
        model.light_diffuse[i] = np.clip(model.light_diffuse[i] * factor, 0.0, 1.0)
        d = _rotate(np.array(model.light_dir[i]), _unit(rng), angle)
        model.light_dir[i] = d / np.linalg.norm(d)
    head = model._model.vis.headlight
    head.diffuse = np.clip(np.array(head.diffuse) * factor, 0.0, 1.0)
    return {"intensity_factor": round(factor, 4), "direction_turn_deg": 12.0 * s}


def perturb_background(model: Any, rng: np.random.Generator, s: int) -> dict:
    import mujoco

    keys = ["table"] + (["floor"] if s >= 2 else []) + (["wall"] if s >= 3 else [])
    colour, alpha = rng.uniform(0.0, 1.0, size=3), 0.3 * s
    touched = []
    for i in range(model._model.nmat):
        name = mujoco.mj_id2name(model._model, mujoco.mjtObj.mjOBJ_MATERIAL, i) or ""
        if name.startswith("robot") or not any(k in name.lower() for k in keys):
            continue
        rgba = np.array(model.mat_rgba[i])
        rgba[:3] = (1 - alpha) * rgba[:3] + alpha * colour
        model.mat_rgba[i] = rgba
        touched.append(name)
    return {"tint": colour.round(3).tolist(), "strength": alpha, "materials": touched}


def perturb_robot(env: Any, rng: np.random.Generator, s: int) -> dict:
    robot = env.robots[0]
    offset = _unit(rng, len(robot._ref_joint_pos_indexes)) * 0.1 * s
    env.sim.data.qpos[robot._ref_joint_pos_indexes] += offset
    env.sim.data.qvel[robot._ref_joint_vel_indexes] = 0.0
    return {"joint_offset_rad": offset.round(4).tolist()}


def perturb_layout(env: Any, rng: np.random.Generator, s: int) -> dict:
    moved = {}
    for name, obj in env.objects_dict.items():
        if not obj.joints:
            continue
        joint = obj.joints[0]
        qpos = np.array(env.sim.data.get_joint_qpos(joint))
        if qpos.shape != (7,):
            continue  # not a free joint
        step = _unit(rng, 2) * 0.015 * s
        yaw = float(rng.uniform(-1, 1) * np.deg2rad(8.0 * s))
        qpos[:2] += step
        qpos[3:] = _quat_mul(_axis_quat(np.array([0.0, 0.0, 1.0]), yaw), qpos[3:])
        env.sim.data.set_joint_qpos(joint, qpos)
        moved[name] = step.round(4).tolist()
    return {"shift_m": moved, "max_turn_deg": 8.0 * s}


def paraphrase(instruction: str, rng: np.random.Generator, s: int) -> str:
    table = dict(_SYNONYMS)
    pattern = r"\b(" + "|".join(re.escape(k) for k in sorted(table, key=len, reverse=True)) + r")\b"
    text = re.sub(pattern, lambda m: table[m.group(1)], instruction)  # one pass: no chained swaps
    if s >= 2:
        text = _FRAMES[int(rng.integers(len(_FRAMES)))].format(text)
    if s >= 3:
        text = f"{_CONTEXT[int(rng.integers(len(_CONTEXT)))]} {text}"
    return text


def add_noise(image: np.ndarray, rng: np.random.Generator, s: int) -> np.ndarray:
    out = image.astype(np.float32)
    if s >= 2:
        import cv2

        out = cv2.GaussianBlur(out, (0, 0), sigmaX=0.75 * (s - 1))
    out += rng.normal(0.0, 4.0 * s, size=out.shape).astype(np.float32)
    return np.clip(out, 0, 255).astype(np.uint8)


class PerturbedLiberoAdapter(LiberoAdapter):
    """A LIBERO task under one of memarena's perturbations; see the module docstring."""

    def __init__(self, suite: Any = None, **options: Any):
        if suite is None:
            from memarena.cards.libero_perturb import SUITE as suite  # noqa: N811
        super().__init__(suite, **options)
        self.dimension, self.severity, self.params = "", 0, {}
        self._noise_rng: np.random.Generator | None = None

    def _resolve(self, spec: Any) -> tuple[str, np.ndarray, str]:
        self.dimension, self.severity, base = parse_task(spec.name)
        return super()._resolve(CARD.task(base))

    def _rng(self, key: EpisodeKey) -> np.random.Generator:
        return key.rng(f"perturb/{self.dimension}")

    def _on_model(self, key: EpisodeKey) -> None:
        self.params, self._noise_rng = {}, None
        model, s = self.sim.model, self.severity
        if self.dimension == "camera":
            self.params = perturb_camera(model, self._rng(key), s)
        elif self.dimension == "light":
            self.params = perturb_light(model, self._rng(key), s)
        elif self.dimension == "background":
            self.params = perturb_background(model, self._rng(key), s)
        elif self.dimension == "noise":
            self._noise_rng = self._rng(key)
            self.params = {"pixel_sigma": 4.0 * s, "blur_sigma_px": 0.75 * (s - 1)}
        elif self.dimension == "language":
            self.params = {"instruction": paraphrase(self.instruction, self._rng(key), s)}

    def _on_state(self, key: EpisodeKey, obs: dict) -> dict:
        if self.dimension not in STATE_DIMENSIONS:
            return obs
        fn = perturb_robot if self.dimension == "robot" else perturb_layout
        self.params = fn(self.base_env, self._rng(key), self.severity)
        self.sim.forward()
        return self.env.regenerate_obs_from_state(self.sim.get_state().flatten())

    def _instruction(self, key: EpisodeKey) -> str:
        return self.params["instruction"] if self.dimension == "language" else self.instruction

    def _image(self, name: str, image: np.ndarray) -> np.ndarray:
        if self._noise_rng is None:
            return image
        return add_noise(image, self._noise_rng, self.severity)

    def _frame(self, obs: dict) -> Frame:
        frame = super()._frame(obs)
        frame.privileged["perturbation"] = {"dimension": self.dimension, "severity": self.severity, **self.params}
        return frame
