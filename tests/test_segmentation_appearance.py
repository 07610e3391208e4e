"""Per-part RGB Gaussian mixtures of eq. (16)-(17) (worker.vision.segmentation.appearance)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from worker.vision.segmentation.appearance import (
    GaussianMixture,
    LabelledView,
    fit_appearance,
    fit_mixture,
)
from worker.vision.segmentation.labels import LabelSpace
from worker.vision.segmentation.settings import AppearanceSettings
from worker.vision.segmentation.state import SegmentationError, SegmentationShapeError

#: Log densities compared with scipy's, nats.
LOG_DENSITY_ATOL = 1e-9
#: Fitted means against the true cluster centres, grey levels.
MEAN_ATOL = 2.0
#: Batched EM against scikit-learn's, relative (the two sum in different orders).
EM_RTOL = 1e-8


def test_log_density_matches_scipy():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(2, 3, 3))
    covs = A @ np.swapaxes(A, 1, 2) * 200 + 100 * np.eye(3)
    means = np.array([[40.0, 80.0, 120.0], [200.0, 30.0, 60.0]])
    gmm = GaussianMixture(np.array([0.3, 0.7]), means, covs)
    x = means[rng.integers(0, 2, 50)] + rng.normal(0, 15, (50, 3))
    expected = np.logaddexp(
        np.log(0.3) + multivariate_normal(means[0], covs[0]).logpdf(x),
        np.log(0.7) + multivariate_normal(means[1], covs[1]).logpdf(x),
    )
    np.testing.assert_allclose(gmm.log_density(x), expected, atol=LOG_DENSITY_ATOL)
    with pytest.raises(SegmentationShapeError, match=r"expected shape \(N, 3\)"):
        gmm.log_density(x[:, :2])


def test_fit_mixture_finds_the_clusters():
    rng = np.random.default_rng(1)
    centres = np.array([[30.0, 30.0, 30.0], [120.0, 60.0, 200.0], [220.0, 210.0, 40.0]])
    samples = np.concatenate([rng.normal(c, 6.0, (400, 3)) for c in centres])
    gmm = fit_mixture(samples, 3, AppearanceSettings(), seed=0)
    found = gmm.means[np.argsort(gmm.means[:, 0])]
    np.testing.assert_allclose(found, centres, atol=MEAN_ATOL)
    np.testing.assert_allclose(gmm.weights.sum(), 1.0)
    few = fit_mixture(samples[:12], 3, AppearanceSettings(), seed=0)  # < 10 per component
    assert few.n_components == 1


def test_fit_appearance_per_part_and_fallback():
    """Person 1: a red part 0 and a blue part 1; part 2 has no pixels (body fallback)."""
    h, w = 40, 40
    image = np.zeros((h, w, 3), dtype=np.uint8)
    persons = np.zeros((h, w), dtype=np.uint8)
    parts = np.full((h, w), -1, dtype=np.int16)
    image[5:35, 5:20] = (200, 20, 20)
    image[5:35, 20:35] = (20, 20, 200)
    persons[5:35, 5:35] = 1
    parts[5:35, 5:20] = 0
    parts[5:35, 20:35] = 1
    noise = np.random.default_rng(2).integers(-3, 4, image.shape)
    view = LabelledView(np.clip(image + noise, 0, 255).astype(np.uint8), persons, parts)
    labels = LabelSpace(np.array([1]), np.array([0, 3]))
    model = fit_appearance([view], labels)
    red, blue = np.array([[200.0, 20.0, 20.0]]), np.array([[20.0, 20.0, 200.0]])
    dens = model.log_part_densities(np.vstack([red, blue]))
    assert dens[0, 0] > dens[0, 1] + 10 and dens[1, 1] > dens[1, 0] + 10
    np.testing.assert_array_equal(model.part_fallback, [False, False, True])
    assert model.parts[2] is model.bodies[0]
    which = np.array([[True, False, False], [False, True, False]])
    sparse = model.log_part_densities(np.vstack([red, blue]), which)
    assert np.isneginf(sparse[0, 1]) and sparse[0, 0] == pytest.approx(dens[0, 0])


def test_fit_appearance_needs_pixels_of_every_person():
    view = LabelledView(
        np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.uint8), np.full((4, 4), -1, np.int16)
    )
    with pytest.raises(SegmentationError, match="person 1: 0 labelled pixels"):
        fit_appearance([view], LabelSpace(np.array([1]), np.array([0, 1])))


def _reference_region_samples(image, regions, n_regions, radius, min_samples):
    """What ``_region_samples`` replaces: one cv2.erode per region mask."""
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    out = []
    for r in range(n_regions):
        mask = regions == r
        if not mask.any():
            out.append(None)
            continue
        core = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
        out.append(image[core if core.sum() >= max(min_samples, 1) else mask])
    return out


@pytest.mark.parametrize("radius, min_samples", [(1, 30), (2, 1), (0, 3)])
def test_region_samples_equal_one_erosion_per_region(radius, min_samples):
    """Blobs of 5 regions (some touching the border, one tiny) on a 60 x 50 label image."""
    from worker.vision.segmentation.appearance import _region_samples

    rng = np.random.default_rng(7)
    regions = np.full((60, 50), -1, dtype=np.int16)
    regions[0:25, 0:20] = 0
    regions[20:60, 10:30] = 1
    regions[30:45, 30:50] = 2
    regions[50:52, 40:42] = 3  # erosion empties it
    regions[rng.random(regions.shape) < 0.05] = 4  # speckle
    image = rng.integers(0, 256, (60, 50, 3), dtype=np.uint8)
    got = _region_samples(image, regions, 6, radius, min_samples)
    want = _reference_region_samples(image, regions, 6, radius, min_samples)
    assert got[5] is None and want[5] is None
    for a, b in zip(got[:5], want[:5], strict=True):
        np.testing.assert_array_equal(a, b)


def test_fit_appearance_is_the_same_with_an_executor():
    from concurrent.futures import ThreadPoolExecutor

    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, (30, 30, 3), dtype=np.uint8)
    persons = np.zeros((30, 30), np.uint8)
    persons[2:28, 2:15], persons[2:28, 15:28] = 1, 2
    parts = np.where(np.arange(30)[:, None] < 15, 0, 1).astype(np.int16).repeat(30, 1)
    view = LabelledView(image, persons, np.where(persons > 0, parts, -1).astype(np.int16))
    labels = LabelSpace(np.array([1, 2]), np.array([0, 2, 4]))
    serial = fit_appearance([view], labels)
    with ThreadPoolExecutor(2) as pool:
        pooled = fit_appearance([view], labels, executor=pool)
    for a, b in zip(serial.parts + serial.bodies, pooled.parts + pooled.bodies, strict=True):
        np.testing.assert_array_equal(a.means, b.means)
        np.testing.assert_array_equal(a.covariances, b.covariances)


def test_batched_em_is_scikit_learns_em():
    """fit_mixtures (batch_em.py) against one sklearn GaussianMixture per pool: same
    k-means++ start, same EM steps and stopping rule, parameters equal to rounding."""
    from sklearn.mixture import GaussianMixture as SkGaussianMixture

    from worker.vision.segmentation.appearance import fit_mixtures

    rng = np.random.default_rng(4)
    settings = AppearanceSettings()
    jobs = []
    for j, n in enumerate((1500, 900, 301)):  # pools of different sizes in one batch
        centres = rng.uniform(20, 230, (3, 3))
        pool = centres[rng.integers(0, 3, n)] + rng.normal(0, rng.uniform(3, 20), (n, 3))
        jobs.append((pool, 3, j))
    jobs.append((jobs[0][0][:700], 5, 9))  # another component count: its own batch
    jobs.append((jobs[0][0][:12], 3, 0))  # < 10 samples per component: one Gaussian
    fitted = fit_mixtures(jobs, settings)
    for (pool, k, seed), got in zip(jobs[:4], fitted[:4], strict=True):
        sk = SkGaussianMixture(
            n_components=k,
            covariance_type="full",
            reg_covar=settings.min_variance,
            max_iter=settings.em_iterations,
            random_state=seed,
            init_params="k-means++",
        ).fit(pool)
        np.testing.assert_allclose(got.weights, sk.weights_, rtol=EM_RTOL, atol=EM_RTOL)
        np.testing.assert_allclose(got.means, sk.means_, rtol=EM_RTOL)
        np.testing.assert_allclose(got.covariances, sk.covariances_, rtol=EM_RTOL)
    assert fitted[4].n_components == 1
    np.testing.assert_allclose(fitted[4].means[0], jobs[4][0].mean(axis=0))


def test_batched_em_from_a_start_is_scikit_learns_em_from_initial_parameters():
    """A job with a start mixture: EM from its parameters, as scikit-learn's GaussianMixture
    given weights_init, means_init and precisions_init; a start with another number of
    Gaussians is ignored (k-means++)."""
    from sklearn.mixture import GaussianMixture as SkGaussianMixture

    from worker.vision.segmentation.appearance import GaussianMixture, fit_mixtures

    rng = np.random.default_rng(7)
    settings = AppearanceSettings()
    centres = rng.uniform(20, 230, (3, 3))
    pool = centres[rng.integers(0, 3, 1200)] + rng.normal(0, 6.0, (1200, 3))
    start = GaussianMixture(
        np.array([0.5, 0.3, 0.2]),
        centres + rng.normal(0, 10.0, (3, 3)),  # the last frame's colours, a little off
        np.repeat((40.0 * np.eye(3))[None], 3, axis=0),
    )
    two = GaussianMixture(np.array([0.5, 0.5]), centres[:2], start.covariances[:2])
    warm, cold, ignored = fit_mixtures(
        [(pool, 3, 0, start), (pool, 3, 0, None), (pool, 3, 0, two)], settings
    )
    sk = SkGaussianMixture(
        n_components=3,
        covariance_type="full",
        reg_covar=settings.min_variance,
        max_iter=settings.em_iterations,
        weights_init=start.weights,
        means_init=start.means,
        precisions_init=np.linalg.inv(start.covariances),
    ).fit(pool)
    np.testing.assert_allclose(warm.weights, sk.weights_, rtol=EM_RTOL, atol=EM_RTOL)
    np.testing.assert_allclose(warm.means, sk.means_, rtol=EM_RTOL)
    np.testing.assert_allclose(warm.covariances, sk.covariances_, rtol=EM_RTOL)
    for field in ("weights", "means", "covariances"):
        np.testing.assert_array_equal(getattr(ignored, field), getattr(cold, field))


def test_appearance_model_survives_its_arrays():
    """appearance_to_arrays / appearance_from_arrays (a checkpoint) keep every mixture, the
    fallback flags and the label space exactly."""
    from worker.vision.segmentation.appearance import appearance_from_arrays, appearance_to_arrays

    rng = np.random.default_rng(2)
    labels = LabelSpace(np.array([1, 2]), np.array([0, 2, 5]))
    image = rng.integers(0, 256, (40, 60, 3)).astype(np.uint8)
    persons = np.zeros((40, 60), np.uint8)
    persons[:, :30], persons[:, 30:] = 1, 2
    parts = np.full((40, 60), -1, np.int16)
    parts[:20, :30], parts[20:, :30] = 0, 1
    parts[:, 30:45], parts[:, 45:] = 0, 2  # person 2's part 1 has no pixels: body fallback
    model = fit_appearance([LabelledView(image, persons, parts)], labels, AppearanceSettings())
    again = appearance_from_arrays(appearance_to_arrays(model), labels)
    assert again.labels.same_as(labels)
    np.testing.assert_array_equal(again.part_fallback, model.part_fallback)
    assert again.part_fallback.tolist() == [False, False, False, True, False]
    for a, b in zip([*model.parts, *model.bodies], [*again.parts, *again.bodies], strict=True):
        for field in ("weights", "means", "covariances"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
