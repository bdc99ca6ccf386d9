"""Scenario files: what a simulation runs, validated by pydantic (errors name the field).

A scenario is a YAML (or JSON) document with ``kind: arm`` or ``kind: pioneer``; the fields are
documented on the models below and in the README. Built-in scenarios live in
``catavs/scenarios/*.yaml`` and are loaded by name.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveFloat,
    PositiveInt,
    ValidationError,
    model_validator,
)

from catavs.camera import CentralCamera, MirrorType, mirror_xi_phi
from catavs.errors import ScenarioError, first_error

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# ------------------------------------------------------------------------------------ camera
class CameraSpec(Strict):
    """A central camera. xi comes from the mirror (Table I): 1 for parabolic, 0 for planar and
    perspective; hyperbolic and elliptical mirrors need ``xi`` or their ``d_m`` and ``p_m``;
    ``mirror: unified`` is a calibrated camera (any ``xi >= 0`` from its file).

    Optional lens distortion and skew, as OpenCV's omnidir / Kalibr's omni-radtan calibrations give
    them (``catavs camera import`` writes this block from their files): ``skew_px``, ``k1``, ``k2``,
    ``p1``, ``p2`` (all 0 by default: the model of eq. (1)). ``gamma_u_px``/``gamma_v_px`` are then
    their f_x/f_y and ``u0_px``/``v0_px`` their c_x/c_y (:meth:`CentralCamera.from_generalized_focal`)."""

    mirror: MirrorType
    xi: float | None = Field(None, ge=0.0, description="<= 1 except for mirror: unified")
    d_m: PositiveFloat | None = None
    p_m: PositiveFloat | None = None
    gamma_u_px: PositiveFloat = Field(description="generalised focal length alpha_u (phi - xi)")
    gamma_v_px: PositiveFloat = Field(description="generalised focal length alpha_v (phi - xi)")
    u0_px: float
    v0_px: float
    width_px: PositiveInt = 640
    height_px: PositiveInt = 480
    max_view_angle_deg: float = Field(180.0, gt=0.0, le=180.0)
    skew_px: float = Field(0.0, description="skew s of OpenCV's K (u = f_x x + s y + c_x)")
    k1: float = Field(0.0, description="radial distortion (OpenCV omnidir / Kalibr omni-radtan)")
    k2: float = Field(0.0, description="radial distortion, r^4 term")
    p1: float = Field(0.0, description="tangential distortion (OpenCV's p1, in its y-down frame)")
    p2: float = Field(0.0, description="tangential distortion (OpenCV's p2)")

    @model_validator(mode="after")
    def _xi_defined(self) -> CameraSpec:
        if self.mirror in (MirrorType.HYPERBOLIC, MirrorType.ELLIPTICAL):
            if self.xi is None and (self.d_m is None or self.p_m is None):
                raise ValueError(f"a {self.mirror.value} mirror needs xi, or d_m and p_m")
            if self.xi is not None and (self.d_m is not None or self.p_m is not None):
                raise ValueError("give xi, or d_m and p_m, not both")
            if self.xi is not None and not 0.0 < self.xi < 1.0:
                raise ValueError(f"a {self.mirror.value} mirror has 0 < xi < 1 (Table I), got {self.xi}")
        elif self.mirror is MirrorType.UNIFIED:
            if self.xi is None or self.d_m is not None or self.p_m is not None:
                raise ValueError("a unified (calibrated) camera needs xi, and no d_m or p_m")
        elif self.xi is not None:
            expected = 1.0 if self.mirror is MirrorType.PARABOLIC else 0.0
            if self.xi != expected:
                raise ValueError(f"a {self.mirror.value} mirror has xi = {expected:g} (Table I), got {self.xi}")
        return self

    def resolved_xi(self) -> float:
        if self.xi is not None:
            return float(self.xi)
        if self.mirror is MirrorType.PARABOLIC:
            return 1.0
        if self.mirror in (MirrorType.PLANAR, MirrorType.PERSPECTIVE):
            return 0.0
        return mirror_xi_phi(self.mirror, self.d_m or 0.0, self.p_m or 0.0)[0]

    def build(self) -> CentralCamera:
        return CentralCamera.from_generalized_focal(
            self.resolved_xi(), self.gamma_u_px, self.gamma_v_px, self.u0_px, self.v0_px,
            self.width_px, self.height_px, self.max_view_angle_deg,
            skew_px=self.skew_px, k1=self.k1, k2=self.k2, p1=self.p1, p2=self.p2,
        )


class CalibrationEstimate(Strict):
    """The calibration the controller believes in; unset fields equal the true camera's
    (distortion errors too: ``k1``, ``k2``, ``p1``, ``p2``, ``skew_px``)."""

    xi: float | None = Field(None, ge=0.0)
    gamma_u_px: PositiveFloat | None = None
    gamma_v_px: PositiveFloat | None = None
    u0_px: float | None = None
    v0_px: float | None = None
    skew_px: float | None = None
    k1: float | None = None
    k2: float | None = None
    p1: float | None = None
    p2: float | None = None

    def apply(self, true: CameraSpec) -> CameraSpec:
        upd = {k: v for k, v in self.model_dump().items() if v is not None}
        return true.model_copy(update=upd)


# ------------------------------------------------------------------------------------ geometry
class LineSpec(Strict):
    """A 3-D line: either ``n``, ``u`` and ``h_m`` (Plücker, as the paper quotes them) or a
    ``point_m`` and a direction ``u``."""

    u: Vec3
    n: Vec3 | None = None
    h_m: PositiveFloat | None = None
    point_m: Vec3 | None = None

    @model_validator(mode="after")
    def _one_form(self) -> LineSpec:
        plucker = self.n is not None and self.h_m is not None
        point = self.point_m is not None
        if plucker == point:
            raise ValueError("give either n and h_m, or point_m (with u)")
        return self


class PoseSpec(Strict):
    """A rigid transformation: translation (m) and rotation vector theta-u (deg)."""

    translation_m: Vec3 = [0.0, 0.0, 0.0]
    rotation_deg: Vec3 = [0.0, 0.0, 0.0]

    def matrix(self) -> np.ndarray:
        from catavs.geometry import pose_from_translation_rotvec

        return pose_from_translation_rotvec(np.array(self.translation_m), np.radians(self.rotation_deg))


class RobotSpec(Strict):
    """The robot carrying the camera (eye-in-hand) or the target (eye-to-hand).

    ``free-flyer``: the twist is integrated exactly (exponential map), no limits. ``ur10``: a
    UR10 arm (DH kinematics, joint limits) with its base at ``base_in_world`` and the tool at
    ``tool_in_flange``; its initial joints come from inverse kinematics seeded at ``q_seed_deg``.
    """

    kind: Literal["free-flyer", "ur10"] = "ur10"
    base_in_world: PoseSpec = PoseSpec()
    tool_in_flange: PoseSpec = PoseSpec()
    q_seed_deg: Annotated[list[float], Field(min_length=6, max_length=6)] = [0, -90, 90, -90, -90, 0]


class GainSpec(Strict):
    """``constant`` (``value``, 1/s) or ``adaptive`` (ViSP's: ``at_zero``, ``at_infinity``,
    ``slope_at_zero``)."""

    kind: Literal["constant", "adaptive"] = "constant"
    value: PositiveFloat = 0.5
    at_zero: PositiveFloat = 2.0
    at_infinity: PositiveFloat = 0.4
    slope_at_zero: PositiveFloat = 30.0


class ArmControlSpec(Strict):
    """``features``: the feature set (``paper``: s = (B3, B4); ``sphere``: the unit normal n;
    ``invariant``: the pair products n_i . n_j and the rotation fitted to the normals,
    :mod:`catavs.feature_sets`). ``interaction``: where L_hat is taken (``estimated``: at the
    current pose with each line's h estimated online, :mod:`catavs.depth`, started from
    ``h_guess_factor`` times the true h at the initial pose; ``hybrid``, sphere set only: per
    line the mean model within 90 degrees of the goal's normal, the current one past it;
    ``planned``, paper and sphere sets: a reference s*(t) along a pose path planned at the first
    step from the first measurement, with a feedforward term, :mod:`catavs.pipeline.planned`).
    ``pose_source``: where the models at the current pose take the pose of the lines (``view``:
    the simulator's true pose; ``lines``: estimated from the measured normals and the model lines,
    :mod:`catavs.pose_lines`)."""

    gain: GainSpec = GainSpec()
    interaction: Literal["desired", "current", "mean", "estimated", "hybrid", "planned"] = "desired"
    features: Literal["paper", "sphere", "invariant"] = "paper"
    h_guess_factor: PositiveFloat = 1.5
    pose_source: Literal["view", "lines"] = "view"
    #: ``estimated``: the relative uncertainty of the controller's calibration (0: taken as exact);
    #: the depth filter's normals may move off eq. (12)'s flow by about this fraction of it
    #: (:attr:`catavs.depth.StateDepthEstimator.sigma_flow`, issue #14).
    calibration_sigma: float = Field(0.0, ge=0.0, lt=1.0)
    #: eq. (20)'s laws (desired, current, mean, estimated, hybrid), near the goal
    #: (:data:`catavs.pipeline.arm.WEAK_MODE_NEAR`): the pseudo-inverse inverts the model's weak
    #: singular directions up to this many times harder (1: the paper's;
    #: :func:`catavs.control.ibvs.prepare_model`, issue #14)
    weak_mode_gain: float = Field(1.0, ge=1.0, le=1000.0)
    max_linear_mps: PositiveFloat = 0.5
    max_angular_radps: PositiveFloat = 1.0
    dt_s: PositiveFloat = 0.04
    max_steps: PositiveInt = Field(3000, le=1_000_000)

    @model_validator(mode="after")
    def _hybrid_is_the_sphere_sets(self) -> ArmControlSpec:
        # hybrid (catavs.feature_sets.hybrid_rows) switches per line on n . n*: the sphere set's model
        if self.interaction == "hybrid" and self.features != "sphere":
            raise ValueError(f"interaction 'hybrid' is the sphere set's (features: sphere), "
                             f"got features: {self.features}")
        if self.interaction == "planned" and self.features == "invariant":  # catavs.pipeline.planned
            raise ValueError("interaction 'planned' is implemented for the paper and sphere sets, "
                             "got features: invariant")
        if self.weak_mode_gain != 1.0 and (self.interaction == "planned" or self.features == "invariant"):
            raise ValueError("weak_mode_gain applies to eq. (20)'s laws; the planned and invariant laws "
                             f"have their own (got interaction: {self.interaction}, features: {self.features})")
        if self.weak_mode_gain != 1.0:
            # a weak direction decays by lambda dt g_i per step, g_i <= G: past 1 it overshoots, past 2
            # it diverges (near the goal the loop is linear, catavs.control.ibvs); lambda at its largest
            g = self.gain
            lam = g.value if g.kind == "constant" else max(g.at_zero, g.at_infinity)
            if lam * self.dt_s * self.weak_mode_gain >= 1.0:
                raise ValueError(f"weak_mode_gain {self.weak_mode_gain:g} x gain {lam:g}/s x dt_s {self.dt_s:g} s = "
                                 f"{lam * self.dt_s * self.weak_mode_gain:.3g}: the weak directions would overshoot "
                                 f"each step; keep it below 1 (weak_mode_gain < {1.0 / (lam * self.dt_s):.3g})")
        return self


class FeatureSpec(Strict):
    """How s is measured. ``sampled``: the conic sampled every ``step_px``, uniform noise along
    its normal (``noise_variance_px2``, or a half-width ``noise_amplitude_px``), refitted with the
    great-circle fit (``fit: sphere``) or the paper's general conic fit (``fit: conic``)."""

    mode: Literal["exact", "sampled", "image"] = "exact"
    step_px: PositiveFloat = 10.0
    noise_variance_px2: float | None = Field(None, ge=0.0)
    noise_amplitude_px: float | None = Field(None, ge=0.0)
    fit: Literal["sphere", "conic"] = "sphere"

    @model_validator(mode="after")
    def _one_noise(self) -> FeatureSpec:
        if self.noise_variance_px2 is not None and self.noise_amplitude_px is not None:
            raise ValueError("give noise_variance_px2 or noise_amplitude_px, not both")
        return self

    def amplitude_px(self) -> float:
        from catavs.measurement import amplitude_from_variance

        if self.noise_amplitude_px is not None:
            return self.noise_amplitude_px
        if self.noise_variance_px2 is not None:
            return amplitude_from_variance(self.noise_variance_px2)
        return 0.0


class RenderSpec(Strict):
    """How ``--features image`` draws the scene: strips (tapes) of ``strip_width_m`` along the
    lines, ``strip_extent_m`` either side of their closest point; marks of ``mark_radius_m``;
    grey levels; blur and sensor noise. The moving-edge tracker searches ``me_range_px`` and follows
    each line image as a pixel conic (``pixel-conic``, calibration-free like ViSP's vpMeEllipse) or
    as the image of a great circle through the estimated camera (``sphere``, faster, but lost when
    the calibration is wrong); the dot tracker's search radius is ``dot_search_px``."""

    strip_width_m: PositiveFloat = 0.02
    strip_extent_m: PositiveFloat = 3.0
    mark_radius_m: PositiveFloat = 0.015
    background: int = Field(40, ge=0, le=255)
    intensity: int = Field(230, ge=0, le=255)
    blur_sigma_px: float = Field(0.8, ge=0.0)
    noise_sigma: float = Field(3.0, ge=0.0)
    me_range_px: PositiveInt = 8
    me_model: Literal["sphere", "pixel-conic"] = "pixel-conic"
    dot_search_px: PositiveInt = 8


class ArmConvergenceSpec(Strict):
    """Converged when |s - s*| stays below the threshold for ``window_steps`` steps
    (``feature_error`` for exact features, ``noisy_feature_error`` for sampled ones,
    ``image_feature_error`` for features tracked in rendered images)."""

    feature_error: PositiveFloat = 1e-6
    noisy_feature_error: PositiveFloat = 0.05
    image_feature_error: PositiveFloat = 0.01
    window_steps: PositiveInt = 10


class ArmScenario(Strict):
    """A 6-DOF positioning task (Section III)."""

    kind: Literal["arm"]
    name: str
    description: str = ""
    configuration: Literal["eye-in-hand", "eye-to-hand"]
    camera: CameraSpec
    camera_estimate: CalibrationEstimate | None = None
    lines: list[LineSpec] = []
    marks_m: list[Vec3] = Field([], description="white marks on the target (eye-to-hand), target frame")
    line_marks: list[Annotated[list[int], Field(min_length=2, max_length=2)]] = Field(
        [], description="lines defined by pairs of marks (indices into marks_m)")
    render: RenderSpec = RenderSpec()
    target_in_camera: PoseSpec = PoseSpec(translation_m=[0.0, 0.0, 0.6], rotation_deg=[180.0, 0.0, 0.0])
    displacement: PoseSpec
    line_direction_error: float = Field(0.0, ge=0.0, lt=1.0)
    robot: RobotSpec = RobotSpec()
    control: ArmControlSpec = ArmControlSpec()
    features: FeatureSpec = FeatureSpec()
    convergence: ArmConvergenceSpec = ArmConvergenceSpec()
    seed: int = Field(0, ge=0)

    @model_validator(mode="after")
    def _lines_defined(self) -> ArmScenario:
        for pair in self.line_marks:
            if not all(0 <= i < len(self.marks_m) for i in pair) or pair[0] == pair[1]:
                raise ValueError(f"line_marks: {pair} must be two distinct indices into marks_m")
        if self.line_marks and self.lines:
            raise ValueError("give the lines either as lines or as line_marks, not both")
        if len(self.lines) + len(self.line_marks) < 3:
            raise ValueError("at least three lines are needed to control 6 DOF")
        return self


class PioneerTargetSpec(Strict):
    """``metric``: the controller is given y* in metres; ``features``: it is given s* measured at
    the desired pose (y*, theta = 0), so a wrong h_hat scales both sides."""

    kind: Literal["metric", "features"] = "metric"
    y_star_m: PositiveFloat = 1.0


class PioneerControlSpec(Strict):
    """The Pioneer's controller (:class:`catavs.control.pioneer.PioneerConfig`, eqs. (32)-(35))."""

    Kp: PositiveFloat = Field(1.0, description="gain of the virtual control (32) on y - y* (1/m^2)")
    Kd: PositiveFloat = Field(2.0, description="gain of the virtual control (32) on tan(theta) (1/m)")
    h_hat_m: PositiveFloat = Field(1.0, description="estimated height of the line (m)")
    v_mps: PositiveFloat = Field(0.1, description="longitudinal velocity (m/s)")
    theta_switch_rad: PositiveFloat = Field(1.2, description="|theta| above which stage 1 starts")
    theta_resume_rad: PositiveFloat = Field(0.5, description="|theta| below which stage 2 resumes")
    dt_s: PositiveFloat = Field(0.04, description="control period (s)")
    h_estimation: Literal["off", "online"] = Field(
        "off", description="online: h estimated from the line's features while driving (catavs.depth), "
        "started from h_hat_m")

    @model_validator(mode="after")
    def _stages(self) -> PioneerControlSpec:
        if not self.theta_resume_rad < self.theta_switch_rad:
            raise ValueError("theta_resume_rad must be below theta_switch_rad")
        return self


class PioneerScenario(Strict):
    """Line following with a Pioneer (Section IV): the line runs along world X at height h."""

    kind: Literal["pioneer"]
    name: str
    description: str = ""
    camera: CameraSpec
    camera_estimate: CalibrationEstimate | None = None
    line_height_m: PositiveFloat = 1.0
    initial_y_m: PositiveFloat = 2.0
    initial_theta_deg: float = Field(0.0, gt=-180.0, lt=180.0)
    target: PioneerTargetSpec = PioneerTargetSpec()
    control: PioneerControlSpec = PioneerControlSpec()
    features: FeatureSpec = FeatureSpec()
    render: RenderSpec = RenderSpec(strip_width_m=0.05, strip_extent_m=30.0, me_range_px=6)
    distance_m: PositiveFloat = 10.0
    settle_fraction: PositiveFloat = 0.05
    convergence_lateral_m: PositiveFloat = 0.02
    convergence_angle_rad: PositiveFloat = 0.02
    wheel_limits: bool = True
    seed: int = Field(0, ge=0)


Scenario = Annotated[ArmScenario | PioneerScenario, Field(discriminator="kind")]


class _ScenarioDoc(BaseModel):
    scenario: Scenario


# ------------------------------------------------------------------------------------ loading
def cameras(scenario: ArmScenario | PioneerScenario):
    """(true camera, estimated camera) of a scenario: the true one draws the images, the estimated
    one (``camera_estimate`` applied, or the true one) is what the tracker and controller use."""
    spec = scenario.camera
    est = scenario.camera_estimate.apply(spec) if scenario.camera_estimate else spec
    return spec.build(), est.build()


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted."""
    folder = resources.files("catavs") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".yaml"))


def _format_validation(source: str, err: ValidationError) -> str:
    skip = {"scenario", "arm", "pioneer"}  # the document's wrapper and the union's tags
    return f"{source}: {first_error(err, 'scenario', model=_ScenarioDoc, skip=lambda p: p in skip)}"


def parse_scenario(data: object, source: str = "scenario") -> ArmScenario | PioneerScenario:
    """Validate a decoded document; :class:`ScenarioError` names the first bad field."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a mapping with a 'kind' field, got {type(data).__name__}")
    if data.get("kind") not in ("arm", "pioneer"):
        raise ScenarioError(f"{source}: kind: must be 'arm' or 'pioneer' (got {data.get('kind')!r})")
    try:
        sc = _ScenarioDoc.model_validate({"scenario": data}).scenario
    except ValidationError as err:
        raise ScenarioError(_format_validation(source, err)) from None
    n = len(getattr(sc, "lines", [])) + len(getattr(sc, "line_marks", []))
    if n > MAX_SCENARIO_LINES:
        raise ScenarioError(f"{source}: {n} lines: at most {MAX_SCENARIO_LINES} (each line is tracked and "
                            "rendered every frame)")
    check_units(data, source)
    return sc


MAX_SCENARIO_BYTES = 1 << 20
"""The largest scenario file :func:`load_scenario` reads (built-in ones are ~2 kB)."""
MAX_SCENARIO_LINES = 64
"""The most 3-D lines (``lines`` plus ``line_marks``) a scenario may have."""


MAX_DT_S = 1.0  # a control period above 1 s is a unit slip (40 for 40 ms), not a controller


class UnitWarning(UserWarning):
    """A value whose unit looks mistaken but may be meant (radians in a ``_deg`` field)."""


def _radian_like(values: list[float]) -> bool:
    """Non-zero angles all within ±2π and not all whole numbers: radians written where degrees
    are expected, most likely (a few degrees are written as whole numbers in practice)."""
    nonzero = [abs(v) for v in values if v != 0]
    return bool(nonzero) and max(nonzero) <= 2 * np.pi and any(v != round(v) for v in nonzero)


def check_units(data: object, source: str = "scenario", path: str = "") -> None:
    """Plausible units in a decoded scenario: ``dt_s`` above :data:`MAX_DT_S` is an error
    (milliseconds written as seconds); a ``_deg`` field whose values look like radians is a
    :class:`UnitWarning` (ambiguous: 1.5° is possible)."""
    import warnings

    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for key, value in items:
        where = f"{path}.{key}" if path else str(key)
        if key == "dt_s" and isinstance(value, int | float) and value > MAX_DT_S:
            raise ScenarioError(f"{source}: {where}: {value:g} s per step is implausible; dt_s is in seconds "
                                f"(40 ms is 0.04)")
        if isinstance(key, str) and key.endswith("_deg"):
            vals = value if isinstance(value, list) else [value]
            if all(isinstance(v, int | float) for v in vals) and _radian_like([float(v) for v in vals]):
                warnings.warn(f"{source}: {where}: {value} look like radians; the field is in degrees",
                              UnitWarning, stacklevel=2)
        if isinstance(value, dict | list):
            check_units(value, source, where)


def load_scenario(name_or_path: str) -> ArmScenario | PioneerScenario:
    """A built-in scenario by name, or a scenario file (YAML or JSON) by path."""
    path = Path(name_or_path)
    if name_or_path in builtin_names():
        text = (resources.files("catavs") / "scenarios" / f"{name_or_path}.yaml").read_text()
        source = f"built-in scenario {name_or_path}"
    elif path.suffix in (".yaml", ".yml", ".json") or path.exists():
        if path.is_dir():
            raise ScenarioError(f"{name_or_path}: is a directory, not a scenario file")
        if not path.is_file():
            raise ScenarioError(f"{name_or_path}: no such scenario file")
        if path.stat().st_size > MAX_SCENARIO_BYTES:
            raise ScenarioError(f"{name_or_path}: {path.stat().st_size} bytes: a scenario file holds at most "
                                f"{MAX_SCENARIO_BYTES >> 20} MB")
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise ScenarioError(f"{name_or_path}: not a text file (not UTF-8)") from None
        except OSError as err:
            raise ScenarioError(f"{name_or_path}: cannot read ({err.strerror})") from None
        source = str(path)
    else:
        raise ScenarioError(
            f"unknown scenario {name_or_path!r}: use one of {', '.join(builtin_names())} or a file path"
        )
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (yaml.YAMLError, json.JSONDecodeError) as err:
        line = getattr(getattr(err, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise ScenarioError(f"{source}: not valid YAML/JSON{where}") from None
    return parse_scenario(data, source)


def scenario_to_json(scenario: ArmScenario | PioneerScenario) -> str:
    """The scenario as JSON text (written into recordings)."""
    return scenario.model_dump_json(indent=None)
