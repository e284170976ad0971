"""Vision: pinhole projection, the JAX image pipeline against OpenCV, features and interaction
matrices against finite differences, the thermal camera against analytic special cases."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from diffcell.vision import camera as cam
from diffcell.vision import features as ft
from diffcell.vision import image as im
from diffcell.vision import thermal as th


def _screw_move(p_c, screw):
    """Camera-frame coordinates of static points after the camera moves by exp(screw)."""
    xi = np.zeros((4, 4))
    xi[:3, :3] = np.array([[0, -screw[5], screw[4]], [screw[5], 0, -screw[3]], [-screw[4], screw[3], 0]])
    xi[:3, 3] = screw[:3]
    T = scipy.linalg.expm(xi)  # new camera pose in the old camera frame
    return (np.asarray(p_c) - T[:3, 3]) @ T[:3, :3]


# Most calls below go through jax.jit: a first eager call dispatches (and compiles) every
# primitive on its own, which costs two to three times one compile of the whole function.


def _fd(fun, h=1e-6):
    cols = []
    for i in range(6):
        e = np.zeros(6)
        e[i] = h
        cols.append((np.asarray(fun(e)) - np.asarray(fun(-e))) / (2 * h))
    return np.stack(cols, -1)


# ------------------------------------------------------------------ camera


def test_intrinsics_and_projection():
    c = cam.pi450()
    assert (c.width, c.height) == (382, 288)
    np.testing.assert_allclose(c.K, [[619.0495, 0, 191.5], [0, 619.0495, 143.5], [0, 0, 1]])
    s = cam.sim_camera()
    p = jnp.array([0.1, -0.05, 0.8])
    xy, z, ok = cam.project(p)
    uv = cam.to_pixels(s, xy)
    np.testing.assert_allclose(uv, [512 + 800 * 0.125, 512 - 800 * 0.0625])
    np.testing.assert_allclose(cam.to_normalized(s, uv), xy)
    assert bool(ok) and bool(cam.in_image(s, uv))
    # behind the camera: finite, flagged invalid
    xy, z, ok = cam.project(jnp.array([0.1, 0.2, -1.0]))
    assert not bool(ok) and np.all(np.isfinite(xy))
    # OpenCV's projectPoints agrees
    uv_cv, _ = cv2.projectPoints(np.array([[0.1, -0.05, 0.8]]), np.zeros(3), np.zeros(3), np.asarray(s.K), None)
    np.testing.assert_allclose(uv_cv.reshape(2), cam.to_pixels(s, cam.project(p)[0]), atol=1e-9)


# ------------------------------------------------------------------ image pipeline vs OpenCV


def _thermal_frame(key, shape=(72, 96)):
    c = cam.Camera(jnp.asarray(150.0), jnp.asarray(150.0), jnp.asarray(47.5), jnp.asarray(35.5), width=shape[1],
                   height=shape[0])
    T = jnp.eye(4).at[:3, 3].set(jnp.array([0.003, -0.002, -0.5]))
    return c, _render(th.HeatModel(), c, T, jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]), jnp.zeros(3), 55.0, 0.03, key)


_render = jax.jit(th.render_thermal_image, static_argnums=0)
_otsu = jax.jit(im.otsu_threshold)


def test_otsu_threshold_and_binary_match_opencv():
    for seed in range(3):
        _, img = _thermal_frame(jax.random.PRNGKey(seed))
        grey = im.to_grey(img, 15.0, 70.0)
        t = _otsu(grey)
        g8 = np.asarray(grey).astype(np.uint8)
        t_cv, b_cv = cv2.threshold(g8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        b = np.asarray(im.binarize(grey, t))
        np.testing.assert_array_equal(b, b_cv > 0)
        assert abs(float(t) - t_cv) <= 1.0
        _, bi_cv = cv2.threshold(g8, t_cv, 255, cv2.THRESH_BINARY_INV)
        np.testing.assert_array_equal(np.asarray(im.binarize(grey, t_cv, inverted=True)), bi_cv > 0)


def test_constant_image_threshold_is_finite():
    t = _otsu(jnp.full((8, 8), 7.0))
    assert float(t) == 7.0 and not bool(im.binarize(jnp.full((8, 8), 7.0), t).any())


def test_sobel_and_erosion_match_opencv(rng):
    g = rng.integers(0, 256, size=(23, 31)).astype(np.float64)
    gx, gy = im.sobel(jnp.asarray(g))
    np.testing.assert_allclose(gx, cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3), atol=1e-9)
    np.testing.assert_allclose(gy, cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3), atol=1e-9)
    b = (rng.random((23, 31)) > 0.3).astype(np.uint8)
    for it in (1, 2):
        np.testing.assert_array_equal(np.asarray(im.erode(jnp.asarray(b, bool), it)),
                                      cv2.erode(b, np.ones((3, 3), np.uint8), iterations=it) > 0)
    # the boundary chain, composed from OpenCV's own functions
    bb = b * 255
    mag = np.abs(cv2.Sobel(bb.astype(np.float64), cv2.CV_64F, 1, 0)) + np.abs(cv2.Sobel(bb.astype(np.float64), cv2.CV_64F, 0, 1))
    ref = (b > 0) & (mag > 0) & ~(cv2.erode(b, np.ones((3, 3), np.uint8)) > 0)
    np.testing.assert_array_equal(np.asarray(im.boundary_mask(jnp.asarray(b, bool))), ref)


def test_moments_match_opencv(rng):
    g = rng.random((17, 25))
    m = ft.image_moments(jnp.asarray(g))
    mc = cv2.moments(g.astype(np.float64))
    for (i, j), v in m.items():
        np.testing.assert_allclose(v, mc[f"m{i}{j}"], rtol=1e-10)
    mu = ft.central_moments(m)
    for (i, j), v in mu.items():
        np.testing.assert_allclose(v, mc[f"mu{i}{j}"], rtol=1e-8, atol=1e-8)
    # orientation of an elongated, rotated blob is its axis angle
    yy, xx = np.mgrid[0:81, 0:81] - 40.0
    a = 0.4
    u, v = np.cos(a) * xx + np.sin(a) * yy, -np.sin(a) * xx + np.cos(a) * yy
    blob = ((u / 30) ** 2 + (v / 8) ** 2 <= 1).astype(float)
    np.testing.assert_allclose(ft.orientation(ft.central_moments(ft.image_moments(jnp.asarray(blob)))), a, atol=0.02)


_fit_geometry = jax.jit(lambda pts: (lambda s, ok: (s, ok, im.ellipse_geometry(s)))(*im.fit_ellipse(pts)))
_from_geometry = jax.jit(im.ellipse_from_geometry)


def test_ellipse_fit_recovers_known_ellipses_under_noise(rng):
    for k in range(4):
        c = rng.uniform(-50, 50, 2)
        ax = np.sort(rng.uniform(10, 40, 2))[::-1]
        ang = rng.uniform(-1.5, 1.5)
        t = rng.uniform(0, 2 * np.pi, 300)
        pts = c + np.stack([ax[0] * np.cos(t), ax[1] * np.sin(t)], -1) @ np.array(
            [[np.cos(ang), np.sin(ang)], [-np.sin(ang), np.cos(ang)]])
        noisy = pts + rng.normal(0, 0.3, pts.shape)
        s, ok, (cc, aa, an) = _fit_geometry(jnp.asarray(noisy))
        assert bool(ok)
        np.testing.assert_allclose(cc, c, atol=0.2)
        np.testing.assert_allclose(aa, ax, rtol=0.02)
        assert abs(np.sin(float(an) - ang)) < 0.03 or ax[0] / ax[1] < 1.1
        # OpenCV's fitEllipse, a second method on the same points
        (cx, cy), (w, h), _ = cv2.fitEllipse(noisy.astype(np.float32))
        np.testing.assert_allclose(cc, [cx, cy], atol=0.3)
        np.testing.assert_allclose(aa, sorted([w / 2, h / 2], reverse=True), rtol=0.03)
        # geometry -> conic -> geometry round trip
        np.testing.assert_allclose(_from_geometry(jnp.asarray(c), jnp.asarray(ax), ang),
                                   _fit_geometry(jnp.asarray(pts))[0], rtol=1e-6, atol=1e-6)


def test_ellipse_fit_degenerate_input_is_flagged_not_nan():
    # unit weights for the unweighted cases (what weights=None means): one compile for the three
    fit = jax.jit(lambda pts, w: (lambda s, ok: (s, ok, im.ellipse_geometry(s)))(*im.fit_ellipse(pts, w)))
    for pts, w in [(jnp.zeros((10, 2)), jnp.ones(10)), (jnp.ones((10, 2)), jnp.zeros(10)),
                   (jnp.stack([jnp.arange(10.0), jnp.arange(10.0)], -1), jnp.ones(10))]:
        s, ok, geometry = fit(pts, w)
        assert not bool(ok) and np.all(np.isfinite(s))
        assert all(np.all(np.isfinite(x)) for x in geometry)


def test_grid_moment_fit_equals_the_point_fit(rng):
    # the separable-moment path of the image pipeline against the dense least squares on points
    x, y = jnp.linspace(-0.3, 0.25, 50), jnp.linspace(-0.2, 0.3, 40)
    X, Y = jnp.meshgrid(x, y)
    w = jnp.asarray(rng.uniform(size=(40, 50)) * (((X - 0.02) / 0.2) ** 2 + ((Y + 0.05) / 0.1) ** 2 < 1))
    grid_fit = jax.jit(im.fit_ellipse_grid)
    s, ok, m, v = grid_fit(w, x, y)
    s0, ok0, m0, v0 = jax.jit(lambda xy, w: (*im.fit_ellipse(xy, w), *im.masked_mean_variance(xy, w)))(
        jnp.stack([X, Y], -1), w)
    assert bool(ok) == bool(ok0)
    np.testing.assert_allclose(s, s0, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(m, m0, atol=1e-12)
    np.testing.assert_allclose(v, v0, rtol=1e-9)
    assert not bool(grid_fit(jnp.zeros((40, 50)), x, y)[1])


def test_pipeline_on_thermal_frame_finds_the_hot_spot():
    c, img = _thermal_frame(jax.random.PRNGKey(3))
    out, (center, axes, _) = jax.jit(lambda x: (lambda out: (out, im.ellipse_geometry(out["ellipse"])))(
        im.process_thermal_image(x, c, 15.0, 70.0)))(img)
    assert bool(out["ellipse_valid"])
    # hole at the world origin, camera 0.5 m in front, offset (3, -2) mm: centre at cx - 0.9, cy + 0.6 px
    center_px = cam.to_pixels(c, center)
    np.testing.assert_allclose(center_px, [47.5 - 0.9, 35.5 + 0.6], atol=0.5)
    np.testing.assert_allclose(out["mean"], center_px, atol=0.5)
    # the contour is an isotherm, i.e. a circle: equal axes, variance r^2 / 2 on both axes
    a = axes * 150.0
    np.testing.assert_allclose(a[0], a[1], rtol=0.06)
    np.testing.assert_allclose(out["variance"], a.mean() ** 2 / 2, rtol=0.15)


# ------------------------------------------------------------------ features vs finite differences


def test_point_interaction_matches_finite_differences(rng):
    P = rng.uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 1.2], (4, 3))
    project = jax.jit(cam.project)
    xy, Z, _ = project(jnp.asarray(P))
    L = ft.points_interaction(xy, Z)
    fd = _fd(lambda e: project(jnp.asarray(_screw_move(P, e)))[0].reshape(-1))
    np.testing.assert_allclose(L, fd, atol=1e-6)


def test_segment_interaction_matches_finite_differences(rng):
    P = rng.uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 1.2], (2, 3))
    xy, Z, _ = cam.project(jnp.asarray(P))
    L = jax.jit(ft.segment_interaction)(xy[0], xy[1], Z[0], Z[1])
    seg = jax.jit(lambda p: (lambda q: ft.segment_features(q[0], q[1]))(cam.project(p)[0]))
    np.testing.assert_allclose(L, _fd(lambda e: seg(jnp.asarray(_screw_move(P, e)))), atol=1e-6)


def test_ellipse_interaction_matches_finite_differences_of_projected_points(rng):
    center = jnp.array([0.05, -0.03, 0.7])
    normal = jnp.array([0.2, -0.1, -1.0])
    r = 0.03
    pts, s0 = jax.jit(lambda c, n: (ft.circle_points(c, n, r, 40), ft.circle_ellipse(c, n, r)))(center, normal)
    pts = np.asarray(pts)
    # independent: fit the conic to the pinhole projections of the circle's points
    fit_projected = jax.jit(lambda p: im.fit_ellipse(cam.project(p)[0])[0])
    np.testing.assert_allclose(fit_projected(jnp.asarray(pts)), s0, rtol=1e-7, atol=1e-10)
    fd = _fd(lambda e: fit_projected(jnp.asarray(_screw_move(pts, e))), h=1e-5)
    circle_interaction = jax.jit(ft.circle_interaction)
    L = circle_interaction(center, normal, r)
    np.testing.assert_allclose(L, fd, atol=1e-6 * np.abs(fd).max())
    assert np.linalg.matrix_rank(np.asarray(L), tol=1e-8) == 5
    # centred fronto-parallel circle: rank 3 (SPEC §4.3)
    Lc = circle_interaction(jnp.array([0.0, 0.0, 0.7]), jnp.array([0.0, 0.0, 1.0]), r)
    assert np.linalg.matrix_rank(np.asarray(Lc), tol=1e-8) == 3
    # plane parameters: 1/Z = alpha X + beta Y + gamma on the circle
    abc = ft.plane_inverse_depth(normal / jnp.linalg.norm(normal), center)
    xy, Z, _ = cam.project(jnp.asarray(pts))
    np.testing.assert_allclose(1 / Z, xy @ abc[:2] + abc[2], rtol=1e-10)


def test_mean_variance_jacobian_is_the_derivative(rng):
    xy = jnp.asarray(rng.normal(size=(10, 2)))
    J = jax.jit(ft.mean_variance_jacobian)(xy)
    ref = jax.jit(jax.jacfwd(lambda p: jnp.concatenate(ft.mean_variance(p.reshape(-1, 2)))))(xy.reshape(-1))
    np.testing.assert_allclose(J, ref, atol=1e-12)
    # ten evenly spaced points of a circle of radius r: variance r^2 / 2 per axis
    ring = ft.circle_points(jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]), 2.0, 10)[:, :2]
    np.testing.assert_allclose(ft.mean_variance(ring)[1], [2.0, 2.0], atol=1e-12)


# ------------------------------------------------------------------ thermal camera


def test_heat_signal_first_pulse_is_the_critically_damped_step_response():
    model = th.HeatModel(delay=1.0)
    dt = 0.01
    Ad, Bd = th.heat_filter_matrices(model, dt)
    def body(x, t):
        x2 = th.heat_step(model, Ad, Bd, x, t)
        return x2, x2[0]
    ts = jnp.arange(0, 1.7, dt)
    _, y = jax.lax.scan(body, jnp.array([20.0, 0.0]), ts)
    t_end = ts + dt
    tau = t_end - 1.0
    inside = (tau > 0) & (tau <= 0.8 + 1e-9)
    wn = model.wn
    truth = 20 + 42.5 * (1 - (1 + wn * tau) * np.exp(-wn * tau))
    np.testing.assert_allclose(np.asarray(y)[inside], np.asarray(truth)[inside], atol=1e-9)
    np.testing.assert_allclose(np.asarray(y)[t_end <= 1.0], 20.0)
    with pytest.raises(ValueError):
        th.HeatModel(duty=1.5)


def test_render_fronto_parallel_is_the_radial_profile_and_batches():
    model = th.HeatModel(noise_std=0.0)
    c = cam.Camera(jnp.asarray(100.0), jnp.asarray(100.0), jnp.asarray(20.0), jnp.asarray(15.0), width=41, height=31)
    T = jnp.eye(4).at[:3, 3].set(jnp.array([0.0, 0.0, -0.4]))
    img = _render(model, c, T, jnp.zeros(3), jnp.array([0, 0, 1.0]), jnp.zeros(3), 60.0, 0.02)
    u = np.arange(41) - 20.0
    rho = 0.4 * u / 100.0
    np.testing.assert_allclose(img[15], 20 + 40 * np.exp(-rho**2 / (2 * 0.02**2)), rtol=1e-10)
    assert float(img.max()) == pytest.approx(60.0)
    # a camera looking away sees ambient everywhere, finite
    away = T.at[:3, :3].set(jnp.diag(jnp.array([1.0, -1.0, -1.0])))
    assert np.allclose(_render(model, c, away, jnp.zeros(3), jnp.array([0, 0, 1.0]), jnp.zeros(3), 60.0, 0.02), 20.0)
    # batched render equals the single renders
    Ts = jnp.stack([T, T.at[0, 3].set(0.01)])
    batch = jax.jit(jax.vmap(lambda t: th.render_thermal_image(model, c, t, jnp.zeros(3), jnp.array([0, 0, 1.0]),
                                                               jnp.zeros(3), 60.0, 0.02)))(Ts)
    np.testing.assert_allclose(batch[0], img)
