"""Particle-based global optimisation of the labelled DoF (paper Sec. 4.1.2, eq. (6)-(9)).

Interacting simulated annealing (ISA; Gall et al. [54], [6]) on

    E(x) = E_S(P^-1(x)) + gamma ||x - P(theta_hat)||^2                      (eq. (6), (9))

(plus kappa E_K(P^-1(x)), the learned landmarks' term, where the views have landmarks and
``global.keypoint_weight`` kappa > 0: ``worker.vision.tracking.keypoint_energy``; not in the
paper)

where x in R^h are the labelled DoF (the projection P keeps the others at the local optimum),
E_S is the silhouette energy of eq. (7)-(8) (``worker.vision.tracking.silhouette_energy``) and
theta_hat the autoregressive prediction. With N = min(20 h, 300) particles and T = 15
iterations:

* initial particles: x_i = (1 - a_i) P(theta_local) + a_i P(theta_hat) + N(0, sigma_0^2), a_i
  evenly spaced in [0, 1] (the two end particles are the two hypotheses themselves, undiffused);
  given further hypotheses (poses that reach into unexplained foreground,
  ``worker.vision.tracking.unexplained``; not in the paper), a fraction of the particles
  starts around them instead, each hypothesis once undiffused;
* iteration t: energies E_i; weights pi_i ~ exp(-beta_t (E_i - min E)); the schedule beta_t is
  *adaptive*: the smallest beta >= beta_{t-1} whose effective sample size
  (sum pi)^2 / sum pi^2 is SURVIVAL_RATE * N (Deutscher & Reid's annealed particle filter uses
  the same survival-rate rule; it needs no knowledge of the scale of E, which for E_S depends on
  lambda, on the image size and on the person);
* selection (the interaction of ISA): particle i is kept with probability pi_i / max_j pi_j,
  otherwise replaced by a particle drawn with probability proportional to pi;
* mutation: x_i += N(0, Sigma_t), Sigma_t = MUTATION_SCALE * the sample covariance of the
  selected particles (+ a small floor), so the search narrows as the particles concentrate
  ("dynamic variance scheme" of [54]); joint limits are enforced by clipping.

After the last weighting the estimate is the best particle seen in any iteration (``"best"``,
the default) or the weighted mean of the final particles (``"mean"``, one more evaluation).
"best" is the default (measurements: docs/notes/tracking.md):
E is evaluated exactly for every particle, so the returned pose never has a higher eq. (6)
energy than either hypothesis (the two undiffused end particles); and a weighted mean of
particles left in two basins (a limb twisted either way) lies between them.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from worker.vision.body.skeleton import ROOT_DOF, Skeleton
from worker.vision.body.template import BodyTemplate
from worker.vision.render import RenderMesh
from worker.vision.tracking.keypoint_energy import KeypointEnergy
from worker.vision.tracking.observations import ViewObservation
from worker.vision.tracking.settings import GlobalOptimisationSettings, TrackingSettings
from worker.vision.tracking.silhouette_energy import EnergyMesh, SilhouetteEnergy

SURVIVAL_RATE = 0.5
"""Effective sample size after weighting, fraction of N, that fixes beta_t (adaptive schedule)."""

MUTATION_SCALE = 0.4
"""c < 1 of Sigma_t = c * sample covariance (dynamic variance scheme of [54])."""

MIN_MUTATION_STD_RAD = 0.005
"""Floor of the mutation std of an angle (joint or root rotation), radians."""

MIN_MUTATION_STD_M = 0.002
"""Floor of the mutation std of a root translation component v, metres."""

DEFAULT_DIFFUSION_M = 0.02
"""Std of the initial Gaussian diffusion of the root translation v, metres (the angles use
``GlobalOptimisationSettings.diffusion_rad``)."""

BETA_SEARCH_STEPS = 60
"""Bisection steps on log(beta) when fitting the survival rate."""

Estimate = Literal["best", "mean"]
DEFAULT_ESTIMATE: Estimate = "best"


class GlobalOptimisationError(ValueError):
    """Bad shape or value handed to the global optimisation."""


@dataclass(frozen=True)
class GlobalResult:
    """Outcome of one global optimisation.

    theta: (D,) float64, the pose P^-1(x*) (radians, and metres for root v).
    energy: E of eq. (6) at theta. silhouette_energy: its E_S part (eq. (7)).
    energy_local: E at theta_local, for comparison.
    n_particles: N. iterations: T.
    best_energies: (T,) lowest E among the particles of each iteration.
    betas: (T,) the annealing schedule beta_t used (1 / energy units).
    estimate: "best" or "mean".
    """

    theta: np.ndarray
    energy: float
    n_particles: int
    iterations: int
    silhouette_energy: float = 0.0
    energy_local: float = 0.0
    best_energies: np.ndarray = field(default_factory=lambda: np.zeros(0))
    betas: np.ndarray = field(default_factory=lambda: np.zeros(0))
    estimate: str = DEFAULT_ESTIMATE


def particle_count(h: int, settings: GlobalOptimisationSettings | None = None) -> int:
    """N = min(particles_per_dof * h, max_particles) (paper: min(20 h, 300))."""
    settings = GlobalOptimisationSettings() if settings is None else settings
    return int(min(settings.particles_per_dof * int(h), settings.max_particles))


def annealing_beta(
    energies: np.ndarray, beta_min: float = 0.0, survival_rate: float = SURVIVAL_RATE
) -> float:
    """Smallest beta >= beta_min with effective sample size <= survival_rate * N.

    energies: (N,) float64. ESS(beta) = (sum w)^2 / sum w^2, w = exp(-beta (E - min E)),
    falls from N at beta = 0 to the number of minimisers as beta -> inf. Returns beta_min when
    ESS(beta_min) is already at or below the target, and beta_min when all energies are equal.
    """
    energies = np.asarray(energies, dtype=np.float64)
    n = energies.size
    spread = energies - energies.min()
    scale = float(spread.max(initial=0.0))
    if n < 2 or scale <= 0.0:
        return float(beta_min)
    target = survival_rate * n

    def ess(beta: float) -> float:
        w = np.exp(-beta * spread)
        return float(w.sum() ** 2 / (w * w).sum())

    if beta_min > 0.0 and ess(beta_min) <= target:
        return float(beta_min)
    # Bracket in units of 1 / spread; ESS >= (number of minimisers), so the top may not reach.
    lo, hi = np.log(max(beta_min, 1e-6 / scale)), np.log(1e6 / scale)
    if ess(np.exp(hi)) > target:
        return float(np.exp(hi))
    for _ in range(BETA_SEARCH_STEPS):
        mid = 0.5 * (lo + hi)
        if ess(np.exp(mid)) > target:
            lo = mid
        else:
            hi = mid
    return float(max(np.exp(hi), beta_min))


def _normalised_weights(energies: np.ndarray, beta: float) -> np.ndarray:
    w = np.exp(-beta * (energies - energies.min()))
    return w / w.sum()


def isa_select(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """ISA selection: indices (N,) of the particles after selection.

    Particle i stays with probability w_i / max w, else it is replaced by one drawn in
    proportion to w (Gall et al. [54], Sec. 3.2). weights: (N,) normalised.
    """
    n = weights.size
    keep = rng.random(n) < weights / weights.max()
    out = np.arange(n)
    replace = np.flatnonzero(~keep)
    if replace.size:
        out[replace] = rng.choice(n, size=replace.size, p=weights)
    return out


def _mutation_factor(particles: np.ndarray, floor_std: np.ndarray) -> np.ndarray:
    """Lower-triangular L with L L^T = MUTATION_SCALE * cov(particles) + diag(floor^2)."""
    h = particles.shape[1]
    if particles.shape[0] > 1:
        cov = np.atleast_2d(np.cov(particles, rowvar=False))
    else:
        cov = np.zeros((h, h))
    sigma = MUTATION_SCALE * cov + np.diag(floor_std**2)
    try:
        return np.linalg.cholesky(sigma)
    except np.linalg.LinAlgError:  # numerically indefinite: clip the spectrum
        values, vectors = np.linalg.eigh(sigma)
        return vectors * np.sqrt(np.maximum(values, floor_std.min() ** 2))


@dataclass(frozen=True, eq=False)
class _Objective:
    """E(x) = E_S(P^-1(x)) + gamma ||x - P(theta_hat)||^2 of eq. (6), (9) on the labelled DoF.

    energy_s: E_S of eq. (7) with ``moving_dofs`` = dofs. theta_local: (D,) the local optimum
    that P^-1 completes x with. dofs: (h,) indices of x in Theta. x_hat: (h,) P(theta_hat).
    gamma: weight of the prediction term, 1 / rad^2 (and 1 / m^2 for root v). keypoints,
    kappa: the landmarks' E_K and its weight (None or 0: no keypoint term).
    """

    energy_s: SilhouetteEnergy
    theta_local: np.ndarray
    dofs: np.ndarray
    x_hat: np.ndarray
    gamma: float
    keypoints: KeypointEnergy | None = None
    kappa: float = 0.0

    def full_pose(self, x: np.ndarray) -> np.ndarray:
        """P^-1: (N, h) -> (N, D)."""
        thetas = np.tile(self.theta_local, (x.shape[0], 1))
        thetas[:, self.dofs] = x
        return thetas

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(E (N,), E_S (N,)) of eq. (6) for particles x (N, h)."""
        thetas = self.full_pose(x)
        e_s = self.energy_s(thetas)
        e = e_s + self.gamma * np.sum((x - self.x_hat) ** 2, axis=1)
        if self.keypoints is not None and self.kappa > 0 and len(self.keypoints):
            e = e + self.kappa * self.keypoints(thetas)
        return e, e_s


@dataclass(frozen=True)
class _Annealing:
    """What the ISA iterations leave: the best particle seen (x (h,), E, E_S), the lowest E
    and beta of every iteration ((T,) each), and the last particles (N, h) with their
    normalised weights (N,)."""

    best_x: np.ndarray
    best_e: float
    best_s: float
    best_energies: np.ndarray
    betas: np.ndarray
    particles: np.ndarray
    weights: np.ndarray


def _resolve_settings(
    settings: TrackingSettings | GlobalOptimisationSettings | None,
    rng: np.random.Generator | int | None,
) -> tuple[str, GlobalOptimisationSettings, np.random.Generator]:
    """Skinning method, the global optimisation's settings and the random generator (seeded
    from ``TrackingSettings.seed`` unless one is given)."""
    method = "dqs"
    seed = 0
    if isinstance(settings, TrackingSettings):
        method, seed, settings = settings.skinning, settings.seed, settings.global_
    settings = GlobalOptimisationSettings() if settings is None else settings
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(seed if rng is None else rng)
    return method, settings, rng


def _checked_inputs(
    template: BodyTemplate,
    theta_local: np.ndarray,
    theta_prediction: np.ndarray,
    dof_indices: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """theta_local (D,), theta_prediction (D,) clamped to the joint limits, and the labelled
    DoF (h,) int64 distinct indices into Theta, checked."""
    skeleton = template.skeleton
    d = skeleton.n_dof
    theta_local = np.asarray(theta_local, dtype=np.float64)
    theta_prediction = np.asarray(theta_prediction, dtype=np.float64)
    for name, value in (("theta_local", theta_local), ("theta_prediction", theta_prediction)):
        if value.shape != (d,):
            raise GlobalOptimisationError(f"{name}: expected shape ({d},), got {value.shape}")
    dofs = np.asarray(dof_indices, dtype=np.int64).reshape(-1)
    if dofs.size and (dofs.min() < 0 or dofs.max() >= d or np.unique(dofs).size != dofs.size):
        raise GlobalOptimisationError(
            f"dof_indices: expected distinct indices in 0..{d - 1}, got {dofs.tolist()}"
        )
    theta_prediction = skeleton.clamp(theta_prediction)
    return theta_local, theta_prediction, dofs


def energy_render_scale(
    observations: Sequence[ViewObservation], settings: GlobalOptimisationSettings
) -> float:
    """The render scale of E_S: ``settings.render_scale``, raised (up to 1) so that the
    median height of the person's silhouettes (pixels, over the views that see him) is at
    least ``settings.render_min_body_px`` grid pixels."""
    scale = settings.render_scale
    if settings.render_min_body_px is None:
        return scale
    heights = []
    for obs in observations:
        rows = np.flatnonzero(obs.silhouette.any(axis=1))
        if rows.size:
            heights.append(rows[-1] - rows[0] + 1)
    if not heights:
        return scale
    return float(min(1.0, max(scale, settings.render_min_body_px / float(np.median(heights)))))


def _silhouette_energy(
    template: BodyTemplate,
    observations: Sequence[ViewObservation],
    visible_parts: Sequence[Collection[int]] | None,
    theta_local: np.ndarray,
    theta_prediction: np.ndarray,
    dofs: np.ndarray,
    settings: GlobalOptimisationSettings,
    *,
    mesh: EnergyMesh | None,
    surface: np.ndarray | None,
    method: str,
    nthreads: int,
    occluders: Sequence[RenderMesh] = (),
) -> SilhouetteEnergy:
    """E_S of eq. (7)-(8) for poses that differ from theta_local (D,) only in ``dofs`` (h,),
    its region of interest holding theta_local and the prediction (D,); occluders: the other
    persons' meshes (``settings.occlusion``)."""
    return SilhouetteEnergy(
        template,
        observations,
        visible_parts,
        theta_reference=theta_local,
        moving_dofs=dofs,
        theta_prediction=theta_prediction,
        lambda_f=settings.lambda_f,
        render_scale=energy_render_scale(observations, settings),
        roi_margin_fraction=settings.roi_margin_fraction,
        mesh=mesh,
        mesh_vertices=settings.energy_mesh_vertices,
        surface=surface,
        method=method,
        nthreads=nthreads,
        occluders=occluders,
        occlusion=settings.occlusion,
        occlusion_depth_margin_m=settings.occlusion_depth_margin_m,
    )


def _local_result(
    theta_local: np.ndarray, e_local: np.ndarray, e_s_local: np.ndarray, estimate: Estimate
) -> GlobalResult:
    """The result of an empty search space (h = 0): the local pose (D,) and its E, E_S."""
    return GlobalResult(
        theta=theta_local.copy(),
        energy=float(e_local[0]),
        n_particles=0,
        iterations=0,
        silhouette_energy=float(e_s_local[0]),
        energy_local=float(e_local[0]),
        estimate=estimate,
    )


def _search_space(
    skeleton, dofs: np.ndarray, settings: GlobalOptimisationSettings, diffusion_m: float
) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The particle search over the labelled DoF (h,): N particles (at least 2), the joint
    limits low, high (h,), the initial diffusion std (h,) (diffusion_m metres for root v,
    ``diffusion_rad`` for angles) and the floor of the mutation std (h,)."""
    n = max(particle_count(dofs.size, settings), 2)
    low = skeleton.lower_limits[dofs]
    high = skeleton.upper_limits[dofs]
    translation = dofs < 3  # root v components (metres); everything else is an angle
    diffusion = np.where(translation, diffusion_m, settings.diffusion_rad)
    floor_std = np.where(translation, MIN_MUTATION_STD_M, MIN_MUTATION_STD_RAD)
    return n, low, high, diffusion, floor_std


def _initial_particles(
    x_local: np.ndarray,
    x_hat: np.ndarray,
    n: int,
    diffusion: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    rng: np.random.Generator,
    x_extra: np.ndarray | None = None,
    extra_fraction: float = 0.0,
) -> np.ndarray:
    """Initial particles (N, h) (Sec. 4.1.2): x_i = (1 - a_i) P(theta_local) + a_i
    P(theta_hat) + N(0, diffusion^2), a_i evenly spaced in [0, 1], the two end particles
    undiffused, clipped to the joint limits [low, high] (h,). x_extra: (K, h) further
    hypotheses; round(extra_fraction * (N - 2)) of the inner particles start around them
    instead (each hypothesis in turn, its first particle undiffused)."""
    h = x_local.size
    a = np.linspace(0.0, 1.0, n)[:, None]
    x = (1.0 - a) * x_local + a * x_hat
    x[1:-1] += rng.normal(size=(n - 2, h)) * diffusion
    if x_extra is not None and len(x_extra) and n > 2:
        m = int(round(extra_fraction * (n - 2)))
        if m > 0:
            rows = np.arange(m)
            extra = x_extra[rows % len(x_extra)].copy()
            extra[len(x_extra) :] += rng.normal(size=(max(m - len(x_extra), 0), h)) * diffusion
            pick = np.linspace(1, n - 2, m).round().astype(np.int64)
            x[pick] = extra
    return np.clip(x, low, high)


def _diffuse_one_joint(
    x: np.ndarray,
    x_extra: np.ndarray | None,
    skeleton: Skeleton,
    dofs: np.ndarray,
    std_rad: float,
    fraction: float,
    low: np.ndarray,
    high: np.ndarray,
    rng: np.random.Generator,
) -> None:
    """In place: ``fraction`` of the inner initial particles x (N, h) (those not started
    around a hypothesis x_extra) get N(0, std_rad^2) more on the angles of one labelled
    joint, drawn per particle (root DoF excepted), then clipped to [low, high] (h,).

    A limb the local optimisation lost lies well away from the local optimum and the
    prediction (a hand 300 mm off is an elbow angle of about 1 rad), beyond
    ``diffusion_rad``; a diffusion that wide on all h DoF at once leaves too few particles
    near any one limb's answer when several limbs are labelled."""
    if x_extra is not None and len(x_extra):
        return  # the reaching poses already start particles far away
    n = x.shape[0]
    revolute = dofs >= ROOT_DOF
    if n <= 2 or not revolute.any() or fraction <= 0:
        return
    owner = np.full(dofs.size, -1)
    owner[revolute] = skeleton.dof_joint[dofs[revolute] - ROOT_DOF]
    joints = np.unique(owner[revolute])
    inner = np.arange(1, n - 1)
    m = int(round(fraction * inner.size))
    if m == 0:
        return
    rows = inner[np.linspace(0, inner.size - 1, m).round().astype(np.int64)]
    chosen = joints[rng.integers(joints.size, size=m)]
    mask = owner[None, :] == chosen[:, None]  # (m, h)
    x[rows] += np.where(mask, rng.normal(size=mask.shape) * std_rad, 0.0)
    x[rows] = np.clip(x[rows], low, high)


def _anneal(
    energy: _Objective,
    x: np.ndarray,
    x_local: np.ndarray,
    iterations: int,
    low: np.ndarray,
    high: np.ndarray,
    floor_std: np.ndarray,
    rng: np.random.Generator,
) -> _Annealing:
    """T iterations of interacting simulated annealing from the particles x (N, h): weight
    by exp(-beta_t E) with the adaptive beta_t, keep the best particle seen, then (except
    after the last weighting) ISA selection and mutation by N(0, Sigma_t) (module docstring)."""
    n = x.shape[0]
    best_x, best_e, best_s = x_local.copy(), np.inf, np.inf
    best_energies = np.zeros(iterations)
    betas = np.zeros(iterations)
    beta = 0.0
    weights = np.full(n, 1.0 / n)
    for t in range(iterations):
        e, e_s = energy(x)
        i = int(np.argmin(e))
        if e[i] < best_e:
            best_x, best_e, best_s = x[i].copy(), float(e[i]), float(e_s[i])
        best_energies[t] = e[i]
        beta = annealing_beta(e, beta)
        betas[t] = beta
        weights = _normalised_weights(e, beta)
        if t == iterations - 1:
            break
        x = x[isa_select(weights, rng)]
        factor = _mutation_factor(x, floor_std)
        x = np.clip(x + rng.normal(size=x.shape) @ factor.T, low, high)
    return _Annealing(best_x, best_e, best_s, best_energies, betas, x, weights)


def _final_estimate(
    run: _Annealing, energy: _Objective, estimate: Estimate, low: np.ndarray, high: np.ndarray
) -> tuple[np.ndarray, float, float]:
    """The estimate x* (h,) with its E and E_S: the best particle seen ("best"), or the
    weighted mean of the last particles clipped to [low, high] ("mean", one more evaluation)."""
    if estimate == "mean":
        mean = np.clip(run.weights @ run.particles, low, high)
        e_mean, e_s_mean = energy(mean[None])
        return mean, float(e_mean[0]), float(e_s_mean[0])
    return run.best_x, run.best_e, run.best_s


def global_optimisation(
    template: BodyTemplate,
    theta_local: np.ndarray,
    theta_prediction: np.ndarray,
    dof_indices: np.ndarray,
    observations: Sequence[ViewObservation],
    visible_parts: Sequence[Collection[int]] | None,
    *,
    settings: TrackingSettings | GlobalOptimisationSettings | None = None,
    rng: np.random.Generator | int | None = None,
    estimate: Estimate = DEFAULT_ESTIMATE,
    mesh: EnergyMesh | None = None,
    surface: np.ndarray | None = None,
    diffusion_m: float = DEFAULT_DIFFUSION_M,
    nthreads: int = 0,
    hypotheses: np.ndarray | None = None,
    hypothesis_fraction: float = 0.5,
    occluders: Sequence[RenderMesh] = (),
    keypoints: KeypointEnergy | None = None,
) -> GlobalResult:
    """Minimise eq. (6) over the DoF ``dof_indices`` by interacting simulated annealing.

    template: the person's BodyTemplate. theta_local: (D,) local optimum (Sec. 4.1.1); the DoF
    outside ``dof_indices`` stay at it (the labelled ones are clamped to the joint limits). theta_prediction: (D,) autoregressive prediction
    theta_hat. dof_indices: (h,) int indices into Theta (the labelled sub-space of P).
    observations: one ViewObservation per view. visible_parts: per view the part ids visible in
    the previous frame, or None (all visible). settings: TrackingSettings (its ``global_``
    part and ``skinning`` are used) or GlobalOptimisationSettings; default settings if None.
    rng: numpy Generator or seed (default: TrackingSettings.seed). estimate: "best" or "mean"
    (module docstring). mesh, surface: see SilhouetteEnergy. diffusion_m: initial diffusion
    of root translation DoF, metres. nthreads: ray-casting threads (0 = all). hypotheses:
    (K, D) further poses the particles start around (hypothesis_fraction of them), or None.
    occluders: the other persons' RenderMeshes at frame t, for ``occlusion`` "depth" and
    "render" of E_S (``worker.vision.tracking.occlusion``). keypoints: the learned
    landmarks' E_K (``keypoint_energy``), weighted by ``keypoint_weight``; None: none.
    Returns a GlobalResult; with h = 0 the local pose and its energy, no particles.
    """
    method, settings, rng = _resolve_settings(settings, rng)
    if estimate not in ("best", "mean"):
        raise GlobalOptimisationError(f"estimate: expected 'best' or 'mean', got {estimate!r}")
    skeleton = template.skeleton
    theta_local, theta_prediction, dofs = _checked_inputs(
        template, theta_local, theta_prediction, dof_indices
    )
    energy_s = _silhouette_energy(
        template,
        observations,
        visible_parts,
        theta_local,
        theta_prediction,
        dofs,
        settings,
        mesh=mesh,
        surface=surface,
        method=method,
        nthreads=nthreads,
        occluders=occluders,
    )
    x_hat = theta_prediction[dofs]
    energy = _Objective(
        energy_s,
        theta_local,
        dofs,
        x_hat,
        float(settings.gamma),
        keypoints,
        float(settings.keypoint_weight),
    )

    e_local, e_s_local = energy(theta_local[dofs][None])
    h = dofs.size
    if h == 0:
        return _local_result(theta_local, e_local, e_s_local, estimate)

    n, low, high, diffusion, floor_std = _search_space(skeleton, dofs, settings, diffusion_m)

    x_local = np.clip(theta_local[dofs], low, high)
    x_extra = None
    if hypotheses is not None and len(hypotheses):
        x_extra = np.clip(np.asarray(hypotheses, dtype=np.float64)[:, dofs], low, high)
    x = _initial_particles(
        x_local, x_hat, n, diffusion, low, high, rng, x_extra, hypothesis_fraction
    )
    if settings.joint_diffusion_rad is not None:
        _diffuse_one_joint(
            x, x_extra, skeleton, dofs, settings.joint_diffusion_rad,
            settings.joint_diffusion_fraction, low, high, rng,
        )  # fmt: skip
    run = _anneal(energy, x, x_local, settings.iterations, low, high, floor_std, rng)

    out_x, out_e, out_s = _final_estimate(run, energy, estimate, low, high)
    return GlobalResult(
        theta=energy.full_pose(out_x[None])[0],
        energy=out_e,
        n_particles=n,
        iterations=settings.iterations,
        silhouette_energy=out_s,
        energy_local=float(e_local[0]),
        best_energies=run.best_energies,
        betas=run.betas,
        estimate=estimate,
    )


__all__ = [
    "DEFAULT_DIFFUSION_M",
    "DEFAULT_ESTIMATE",
    "GlobalOptimisationError",
    "GlobalResult",
    "MUTATION_SCALE",
    "SURVIVAL_RATE",
    "annealing_beta",
    "global_optimisation",
    "isa_select",
    "particle_count",
]
