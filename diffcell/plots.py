"""Matplotlib figures shared by the CLI and reports (Agg backend, no display needed)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "force_ellipsoid_figure",
    "clik_history_figure",
    "capability_map_figure",
    "attachment_points_figure",
    "workspace_figure",
    "leg_forces_figure",
    "leg_lengths_figure",
    "pareto_figure",
    "grouped_bars_figure",
    "convergence_figure",
    "png_bytes",
    "render_png",
    "design_figures_png",
    "serve",
    "drilling_series_figure",
    "loop_step_figure",
    "loop_bode_figure",
    "loop_nichols_figure",
    "thermal_episode_figure",
]


def _panel_corners(center, u, v, width, height):
    c = np.asarray(center)
    return np.array([c + su * width / 2 * u + sv * height / 2 * v
                     for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1), (-1, -1))])


def force_ellipsoid_figure(frames, tcp, lengths, axes, normal, panel, title=""):
    """3-D view of the arm (DH frame origins), the panel and the force ellipsoid at the TCP.

    Args:
      frames: (n+1, 4, 4) joint frames; tcp: (4, 4) TCP transform (m).
      lengths, axes: force-ellipsoid semi-axes (3,) and axes (3, 3) as columns.
      normal: (3,) drill direction; panel: dict with center, u, v, width, height.
    """
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="3d")
    origins = np.vstack([frames[:, :3, 3], tcp[:3, 3]])
    ax.plot(*origins.T, "-o", color="tab:gray", lw=3, ms=4, label="arm (DH frame origins)")
    corners = _panel_corners(panel["center"], panel["u"], panel["v"], panel["width"], panel["height"])
    ax.plot(*corners.T, color="tab:brown", label="panel")
    # Ellipsoid drawn to scale relative to its longest axis (0.35 m on screen).
    scale = 0.35 / float(np.max(lengths))
    t, p = np.meshgrid(np.linspace(0, 2 * np.pi, 40), np.linspace(0, np.pi, 20))
    sphere = np.stack([np.cos(t) * np.sin(p), np.sin(t) * np.sin(p), np.cos(p)], axis=-1)
    surface = tcp[:3, 3] + (sphere * (scale * np.asarray(lengths))) @ np.asarray(axes).T
    ax.plot_surface(surface[..., 0], surface[..., 1], surface[..., 2], color="tab:blue", alpha=0.25,
                    linewidth=0)
    major = np.asarray(axes)[:, 0] * scale * lengths[0]
    ax.plot(*np.stack([tcp[:3, 3] - major, tcp[:3, 3] + major]).T, color="tab:blue",
            label="force ellipsoid major axis")
    a = np.asarray(normal) / np.linalg.norm(normal) * 0.3
    ax.quiver(*tcp[:3, 3], *a, color="tab:red", label="drill axis")
    allpts = np.vstack([origins, corners, surface.reshape(-1, 3)])
    mid, span = allpts.mean(0), (allpts.max(0) - allpts.min(0)).max() / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(mid[2] - span, mid[2] + span)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    return fig


def clik_history_figure(points):
    """Task-error norm (log) and objective W per CLIK iteration, one line per drill point."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, pt in enumerate(points):
        err = np.maximum(np.asarray(pt["clik_task_error_history"]), 1e-16)
        a1.semilogy(err, label=f"point {i}")
        a2.plot(pt["clik_objective_history"], label=f"point {i}")
    a1.set_xlabel("iteration")
    a1.set_ylabel("task error norm [m, rad]")
    a1.set_title("CLIK task error")
    a2.set_xlabel("iteration")
    a2.set_ylabel("W")
    a2.set_title("null-space objective W")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        if len(points) <= 10:
            a.legend(fontsize=8)
    fig.tight_layout()
    return fig


def capability_map_figure(cap, drill_points_uv=None):
    """Heat map of the force transmission ratio along the drill axis over the panel grid."""
    us, vs = np.asarray(cap["u_m"]), np.asarray(cap["v_m"])
    beta = np.asarray(cap["force_transmission_ratio"], float)
    feasible = np.asarray(cap["feasible"], bool)
    shown = np.where(feasible, beta, np.nan)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))

    def extent(x):
        d = (x[1] - x[0]) / 2 if len(x) > 1 else 0.05
        return x[0] - d, x[-1] + d

    ext = (*extent(us), *extent(vs))
    im = a1.imshow(shown, origin="lower", extent=ext, aspect="equal", cmap="viridis")
    fig.colorbar(im, ax=a1, label="force transmission ratio beta(a) [1/m]")
    bad = np.argwhere(~feasible)
    if len(bad):
        a1.plot(us[bad[:, 1]], vs[bad[:, 0]], "rx", label="no feasible configuration")
        a1.legend(fontsize=8, loc="lower right")
    a1.set_title("force capability along the drill axis")
    track = np.where(feasible, np.asarray(cap["track_position_m"], float), np.nan)
    im2 = a2.imshow(track, origin="lower", extent=ext, aspect="equal", cmap="magma")
    fig.colorbar(im2, ax=a2, label="optimal track position [m]")
    a2.set_title("optimal track position")
    for a in (a1, a2):
        a.set_xlabel("panel u [m] (horizontal)")
        a.set_ylabel("panel v [m] (vertical)")
        if drill_points_uv is not None and len(drill_points_uv):
            uv = np.asarray(drill_points_uv)
            a.plot(uv[:, 0], uv[:, 1], "w*", ms=12, mec="k")
    fig.tight_layout()
    return fig


_LEG_COLORS = plt.cm.tab10(np.arange(6))


def attachment_points_figure(A0, B0, A, B, title=""):
    """Base and top joint layouts: the SPEC's initial design (hollow) vs this design (filled)."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.8))
    for ax, P0, P, label in ((axes[0], A0, A, "base joints a_i (base frame)"),
                             (axes[1], B0, B, "top joints b~_i (platform frame)")):
        ax.plot(*np.vstack([P0[:, :2], P0[:1, :2]]).T, "--", color="0.6", lw=1)
        ax.plot(*np.vstack([P[:, :2], P[:1, :2]]).T, "-", color="0.3", lw=1)
        ax.scatter(P0[:, 0], P0[:, 1], facecolors="none", edgecolors="0.5", s=80, label="initial design")
        ax.scatter(P[:, 0], P[:, 1], c=_LEG_COLORS, s=60, label="this design", zorder=3)
        for i, p in enumerate(P):
            ax.annotate(str(i + 1), p[:2], textcoords="offset points", xytext=(5, 5), fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(label)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def workspace_figure(zs, areas, sections, volume, volume_grid):
    """Slice area against height, and cross-sections of the positional workspace."""
    fig = plt.figure(figsize=(12, 4.5))
    ax = fig.add_subplot(1, 3, 1)
    ax.plot(np.asarray(areas) * 1e4, zs)
    ax.set_xlabel("slice area [cm^2]")
    ax.set_ylabel("platform height z [m]")
    ax.set_title(f"V_W = {volume * 1e3:.3f} L (grid {volume_grid * 1e3:.3f} L)")
    ax.grid(True, alpha=0.3)
    ax2 = fig.add_subplot(1, 3, (2, 3))
    x, y = np.asarray(sections["x"]), np.asarray(sections["y"])
    colors = plt.cm.viridis(np.linspace(0, 0.9, len(sections["z"])))
    for z, mask, c in zip(sections["z"], sections["masks"], colors):
        if np.any(mask):
            ax2.contour(x, y, np.asarray(mask, float), levels=[0.5], colors=[c])
        ax2.plot([], [], color=c, label=f"z = {z:.3f} m")
    ax2.set_aspect("equal")
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("workspace cross-sections (zero orientation)")
    ax2.legend(fontsize=8)
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def _per_leg_panels(ts, series, titles, ylabel, height, sharey, limits=()):
    """One panel per case, one line per leg; optional horizontal limit lines."""
    fig, axes = plt.subplots(1, len(series), figsize=(4.2 * len(series), height), sharey=sharey)
    axes = np.atleast_1d(axes)
    for ax, t, y, title in zip(axes, ts, series, titles):
        for i in range(6):
            ax.plot(t, y[:, i], color=_LEG_COLORS[i], label=f"leg {i + 1}")
        for lim in limits:
            ax.axhline(lim, color="r", ls="--", lw=1)
        ax.set_xlabel("t [s]")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel(ylabel)
    axes[0].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def leg_forces_figure(ts, forces, titles):
    """Leg forces over time, one panel per case."""
    return _per_leg_panels(ts, forces, titles, "leg force [N] (> 0 pushes the platform)", 3.8, False)


def leg_lengths_figure(ts, lengths, titles, leg_range):
    """Leg lengths over time against the actuator range."""
    return _per_leg_panels(ts, lengths, titles, "leg length [m]", 3.5, True, tuple(leg_range))


# --------------------------------------------------------------------------- drilling


def drilling_series_figure(t, grid, series, title):
    """Time series of the drilling grid, one column per thrust set-point, one line per misalignment.

    Args:
      t: (T,) s; grid: list of (f_d N, misalignment deg) per episode; series: {ylabel: (E, T)}.
    """
    forces = sorted({g[0] for g in grid})
    fig, axes = plt.subplots(len(series), len(forces), figsize=(4.2 * len(forces), 2.8 * len(series)),
                             squeeze=False, sharex=True)
    cmap = plt.get_cmap("viridis")
    angles = sorted({g[1] for g in grid})
    for r, (ylabel, data) in enumerate(series.items()):
        for c, f in enumerate(forces):
            ax = axes[r, c]
            for e, (fd, a) in enumerate(grid):
                if fd != f:
                    continue
                ax.plot(t, data[e], color=cmap(angles.index(a) / max(1, len(angles) - 1)), lw=1.2,
                        label=f"{a:g} deg")
            ax.grid(alpha=0.3)
            if r == 0:
                ax.set_title(f"{title}: f_d = {f:g} N")
            if c == 0:
                ax.set_ylabel(ylabel)
            if r == len(series) - 1:
                ax.set_xlabel("t (s)")
    axes[0, -1].legend(title="initial misalignment", fontsize=8)
    fig.tight_layout()
    return fig


def loop_step_figure(reports):
    """Closed-loop unit-step responses of the discretised force/moment loops (with the delay)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for r in reports:
        ax.plot(r["t"], r["y"], label=f"{r['loop']}: settles {r['settling_time_s']:.2f} s")
    ax.axhline(1.02, color="k", lw=0.5, ls=":")
    ax.axhline(0.98, color="k", lw=0.5, ls=":")
    ax.set_xlim(0, 1.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("closed-loop step response")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _frequency_response(L, w):
    import control

    resp = control.frequency_response(L, w)
    return np.asarray(resp.magnitude).ravel(), np.unwrap(np.asarray(resp.phase).ravel())


def loop_bode_figure(loops, names, w=None):
    """Bode plot of the discretised open loops ``C_d G_d z^-4`` (python-control frequency responses)."""
    w = np.geomspace(1.0, 0.99 * np.pi / loops[0].dt, 600) if w is None else w
    fig, (am, ap) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for L, name in zip(loops, names):
        mag, ph = _frequency_response(L, w)
        am.semilogx(w, 20 * np.log10(mag), label=name)
        ap.semilogx(w, np.degrees(ph))
    am.axhline(0, color="k", lw=0.5)
    ap.axhline(-180, color="k", lw=0.5)
    am.set_ylabel("|L| (dB)")
    ap.set_ylabel("phase (deg)")
    ap.set_xlabel("w (rad/s)")
    am.legend(fontsize=8)
    for a in (am, ap):
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def loop_nichols_figure(loops, names, w=None):
    """Nichols chart (open-loop gain vs phase) of the discretised loops; the critical point is
    (-180 deg, 0 dB), the box marks GM 12 dB / PM 50 deg."""
    w = np.geomspace(1.0, 0.99 * np.pi / loops[0].dt, 600) if w is None else w
    fig, ax = plt.subplots(figsize=(6.5, 5))
    for L, name in zip(loops, names):
        mag, ph = _frequency_response(L, w)
        ax.plot(np.degrees(ph), 20 * np.log10(mag), label=name)
    ax.plot([-230, -130, -130, -230, -230], [-12, -12, 12, 12, -12], "k:", lw=0.8, label="GM 12 dB, PM 50 deg")
    ax.plot(-180, 0, "r+", ms=12)
    ax.set_xlim(-400, 0)
    ax.set_ylim(-60, 40)
    ax.set_xlabel("open-loop phase (deg)")
    ax.set_ylabel("open-loop gain (dB)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def thermal_episode_figure(t, series, safety_radius, qd_limit_deg, title=""):
    """Monitoring episode (SPEC §4.4), as the source's figures: task velocities, feature errors,
    commanded joint velocities and the obstacle distance against time.

    ``series``: ``task_norms`` {name: (T,) rad/s}, ``mean_error_px`` (T,), ``variance_error_px2``
    (T,), ``qd_deg_s`` (T, 7), ``distance`` (T,) m, ``drilling`` (T,) bool.
    """
    fig, ax = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    for name, v in series["task_norms"].items():
        ax[0].plot(t, v, label=name)
    ax[0].set_ylabel("|task q'| [rad/s]")
    ax[0].legend(fontsize=7, ncol=4)
    ax[1].plot(t, series["mean_error_px"], label="|s_m - s_m*| [px]")
    ax[1].plot(t, np.sqrt(series["variance_error_px2"]), label="sqrt |s_v - s_v*| [px]")
    ax[1].set_ylabel("feature error")
    ax[1].legend(fontsize=7)
    ax[2].plot(t, series["qd_deg_s"])
    for sgn in (-1, 1):
        ax[2].axhline(sgn * qd_limit_deg, color="k", ls="--", lw=0.8)
    ax[2].set_ylabel("commanded q' [deg/s]")
    ax[3].plot(t, series["distance"], label="distance")
    ax[3].axhline(safety_radius, color="r", ls="--", lw=0.8, label="safety radius")
    ax[3].set_ylabel("obstacle distance [m]")
    ax[3].set_xlabel("t [s]")
    ax[3].legend(fontsize=7)
    drill = np.asarray(series["drilling"], bool)
    for a in ax:
        a.fill_between(t, 0, 1, where=drill, transform=a.get_xaxis_transform(), color="orange", alpha=0.15, lw=0)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def pareto_figure(W1, V_W, optima, title=""):
    """NSGA-II front, mean leg force W1 (N) against workspace V_W (shown in L), with the
    weighted-sum optima marked (``optima``: dicts with k2, W1, V_W)."""
    fig, ax = plt.subplots(figsize=(6.5, 4.8))
    order = np.argsort(np.asarray(W1))
    ax.plot(np.asarray(W1)[order], np.asarray(V_W)[order] * 1e3, "o-", ms=3, lw=1, color="0.4",
            label="NSGA-II front")
    markers = ["*", "D", "s", "^", "v", "P"]
    for i, o in enumerate(sorted(optima, key=lambda o: -o["k2"])):
        ax.scatter([o["W1"]], [o["V_W"] * 1e3], s=140, marker=markers[i % len(markers)], zorder=3,
                   label=f"{o['method']} optimum, k1 = {o['k1']:g}, k2 = {o['k2']:g}")
    ax.set_xlabel("W1: mean leg-force norm [N]")
    ax.set_ylabel("V_W: workspace [L]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def grouped_bars_figure(labels, series: dict, ylabel: str, title=""):
    """Bars per label, one colour per series (``{name: values}``); None values are skipped."""
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(labels) * max(len(series), 1)), 4.5))
    x = np.arange(len(labels))
    width = 0.8 / max(len(series), 1)
    for j, (name, values) in enumerate(series.items()):
        vals = np.array([np.nan if v is None else v for v in values], float)
        ax.bar(x + (j - (len(series) - 1) / 2) * width, vals, width, label=name)
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=35, ha="right", fontsize=8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def convergence_figure(histories: dict, title=""):
    """Best cost against cumulative evaluations, one line per method (``{name: history}``,
    each with ``best`` and ``evaluations``)."""
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for name, h in histories.items():
        best = np.array([np.nan if v is None else v for v in h.get("best", [])], float)
        ev = np.array([np.nan if v is None else v for v in h.get("evaluations", [])], float)
        if best.size and ev.size == best.size:
            ax.plot(ev, best, drawstyle="steps-post", label=name)
    ax.set_xlabel("function evaluations")
    ax.set_ylabel("best F")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- rendering


def png_bytes(figure, dpi: int = 120) -> bytes:
    """``figure`` as PNG bytes (tight bounding box), then closed."""
    import io

    buf = io.BytesIO()
    figure.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(figure)
    return buf.getvalue()


def render_png(name: str, figure_fn: str, *args, **kwargs) -> dict[str, bytes]:
    """``{name: PNG bytes}`` of ``figure_fn(*args, **kwargs)`` (a figure function of this module,
    by name): a picklable job for a worker process (only matplotlib and NumPy are imported)."""
    return {name: png_bytes(globals()[figure_fn](*args, **kwargs))}


def design_figures_png(where: str, data: dict, label: str, titles) -> dict[str, bytes]:
    """The three per-design figures of a sweep run as ``{where + file name: PNG bytes}``:
    initial vs optimised joints, the workspace, the leg forces along the figure cases.

    ``data``: the design's arrays (``diffcell.jobs.sweep.figure_data``: ``A0``, ``B0``, ``A``,
    ``B`` (6, 3) m; ``zs``, ``areas``, ``sections``, ``V_W``, ``V_W_grid``; ``t`` and
    ``forces`` by case); ``titles``: ``{case: panel title}`` in panel order.
    """
    return {
        where + "attachment_points.png": png_bytes(attachment_points_figure(
            data["A0"], data["B0"], data["A"], data["B"], title=f"{label}: initial vs optimised")),
        where + "workspace.png": png_bytes(workspace_figure(
            data["zs"], data["areas"], data["sections"], data["V_W"], data["V_W_grid"])),
        where + "leg_forces.png": png_bytes(leg_forces_figure(
            [data["t"][c] for c in titles], [data["forces"][c] for c in titles], list(titles.values()))),
    }


def serve() -> None:
    """A figure worker process: read pickled ``(function name, args)`` jobs from stdin, run
    this module's function, write the pickled ``(ok, result or error text)`` to stdout, until
    stdin closes. Started by the CLI as ``python -c "from diffcell.plots import serve; serve()"``
    (a plain subprocess, not multiprocessing: spawning would re-run the caller's ``__main__``)."""
    import os
    import pickle
    import sys

    jobs = sys.stdin.buffer
    answers = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # stray prints must not corrupt the answers
    while True:
        try:
            name, args = pickle.load(jobs)
        except EOFError:
            return
        try:
            answer = (True, globals()[name](*args))
        except Exception as exc:  # noqa: BLE001  reported to the caller, which renders it itself
            answer = (False, f"{type(exc).__name__}: {exc}")
        pickle.dump(answer, answers)
        answers.flush()
