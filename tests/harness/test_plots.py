"""Figures: the files are real PNGs of the expected size and the artists show the given data."""

from __future__ import annotations

import itertools

import imageio.v3 as iio
import numpy as np
import pytest

from dkcf_env.harness import plots
from dkcf_env.harness.recording import VIEWS, DetectionLog, Recording, TrackLog
from trackers.tracks import TrackSet

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ----------------------------------------------------------------------------- a recording
def _bounce(a, b, speed, t):
    """Position on segment a -> b at time t, moving at ``speed`` and reversing at the ends."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = np.linalg.norm(b - a)
    s = np.mod(speed * t, 2 * length)
    s = np.where(s > length, 2 * length - s, s)
    return a + (b - a) * (s / length)[:, None]


def make_recording(seed: int = 0, T: int = 150, dt: float = 0.1) -> Recording:
    """Seeded synthetic episode: 3 bouncing objects, 2 robots, noisy tracks of both views.

    Robot 1 has a growing localisation drift (an offset of its believed world), every object
    has a track with noise and gaps, object 2's track changes id half-way (an identity
    switch), and robot 0 keeps a false track on a static point.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    paths = [((-4, -2), (4, -2), 0.8), ((-3, 3), (3, -1), 0.6), ((2, 4), (2, -4), 1.0)]
    obj = np.stack([_bounce(a, b, v, t) for a, b, v in paths], axis=1)  # (T, M, 2)
    vel = np.gradient(obj, dt, axis=0)
    M, agents = obj.shape[1], ["robot_0", "robot_1"]
    true_pose = np.zeros((T, 2, 3))
    true_pose[:, 0] = np.c_[-5 + 0.05 * t, -5 + 0 * t, 0 * t]
    true_pose[:, 1] = np.c_[5 - 0.05 * t, 5 + 0 * t, np.pi + 0 * t]
    drift = {"robot_0": np.zeros((T, 2)), "robot_1": np.c_[0.02 * t, -0.01 * t]}
    pose = true_pose.copy()
    pose[:, 1, :2] += drift["robot_1"]
    visible = rng.random((T, 2, M)) < 0.8
    tracks, detections = {}, {}
    for agent in agents:
        detections[agent] = DetectionLog.from_frames(
            [obj[k] + rng.normal(0, 0.05, (M, 2)) for k in range(T)],
            [np.tile(np.eye(2) * 0.05**2, (M, 1, 1)) for _ in range(T)],
        )
        for v_i, view in enumerate(VIEWS):
            sets = []
            base = 100 * (agents.index(agent) + 1) + 10 * v_i
            for k in range(T):
                ids, xs, Ps = [], [], []
                for m in range(M):
                    if (k + 7 * m) % 40 < 4:  # a gap every 4 s
                        continue
                    tid = base + m + (5 if m == 2 and k >= T // 2 else 0)
                    p = obj[k, m] + drift[agent][k] + rng.normal(0, 0.1, 2)
                    ids.append(tid)
                    xs.append([p[0], vel[k, m, 0], p[1], vel[k, m, 1]])
                    Ps.append(np.diag(rng.uniform(0.01, 0.05, 4)))
                if agent == "robot_0" and 20 <= k < 60:
                    ids.append(base + 9)
                    xs.append([-6.0, 0.0, 6.0, 0.0])
                    Ps.append(np.eye(4) * 0.04)
                sets.append(TrackSet(np.array(ids), np.array(xs), np.array(Ps)))
            tracks[(agent, view)] = TrackLog.from_sets(sets)
    return Recording(
        scenario_name="synthetic",
        variant="dkcf-adaptive",
        seed=seed,
        dt=dt,
        agents=agents,
        t=t,
        object_ids=np.array([11, 12, 13]),
        object_pos=obj,
        object_vel=vel,
        visible=visible,
        true_pose=true_pose,
        pose=pose,
        pose_cov=np.tile(np.eye(3) * 0.01, (T, 2, 1, 1)),
        detections=detections,
        tracks=tracks,
        messages={"sent": np.ones((T, 2), np.int64)},
    )


@pytest.fixture(scope="module")
def rec() -> Recording:
    return make_recording()


def read_png(path) -> np.ndarray:
    with open(path, "rb") as fh:
        assert fh.read(8) == PNG_MAGIC
    img = iio.imread(path)
    assert img.dtype == np.uint8 and img.ndim == 3
    assert img[..., :3].astype(float).var() > 10.0  # not a blank canvas
    return img


def lines_by_kind(ax) -> dict[str, list]:
    out: dict[str, list] = {}
    for line in ax.get_lines():
        kind = (line.get_gid() or "").split(":")[0]
        out.setdefault(kind, []).append(line)
    return out


# ----------------------------------------------------------------------------- tracks vs truth
@pytest.mark.parametrize("show_robots", [False, True])
def test_tracks_vs_truth_draws_every_truth_and_track(rec, show_robots):
    fig = plots.tracks_vs_truth_figure(rec, show_robots=show_robots)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == len(rec.agents) * len(VIEWS)
    for ax, (agent, view) in zip(axes, itertools.product(rec.agents, VIEWS)):
        log = rec.tracks[(agent, view)]
        kinds = lines_by_kind(ax)
        n_tracks = len(np.unique(log.ids))
        assert len(ax.get_lines()) == len(rec.object_ids) + n_tracks + int(show_robots)
        assert len(kinds["truth"]) == len(rec.object_ids)
        for m, line in enumerate(kinds["truth"]):
            assert line.get_linestyle() == "-"
            np.testing.assert_array_equal(line.get_xydata(), rec.object_pos[:, m])
        assert sorted(int(ln.get_gid().split(":")[1]) for ln in kinds["track"]) == sorted(
            np.unique(log.ids).tolist()
        )
        for line in kinds["track"]:
            tid = int(line.get_gid().split(":")[1])
            assert line.get_linestyle() == "--"
            xy = line.get_xydata()
            drawn = xy[~np.isnan(xy[:, 0])]
            np.testing.assert_array_equal(drawn, log.pos[log.ids == tid])
            frames = log.frame[log.ids == tid]
            assert np.isnan(xy[:, 0]).sum() == np.sum(np.diff(frames) > 1)  # one break per gap
        if show_robots:
            np.testing.assert_array_equal(
                kinds["robot"][0].get_xydata(), rec.true_pose[:, rec.agent_index(agent), :2]
            )


def test_tracks_vs_truth_png(rec, tmp_path):
    path = plots.tracks_vs_truth(rec, tmp_path / "sub" / "tracks.png", dpi=50)
    assert path == tmp_path / "sub" / "tracks.png"
    img = read_png(path)
    assert img.shape[:2] == (2 * 4.5 * 50, 2 * 6.2 * 50)  # rows x cols of 6.2 x 4.5 in panels


def test_unknown_agent_raises(rec):
    with pytest.raises(ValueError, match="robot_7"):
        plots.tracks_vs_truth_figure(rec, agents=["robot_7"])


# ----------------------------------------------------------------------------- assignment
def _brute_force(obj: np.ndarray, trk: np.ndarray, gate: float) -> tuple[int, float]:
    """(most in-gate pairs, least total distance among those) over all partial matchings."""
    best = (0, 0.0)
    M, n = len(obj), len(trk)
    for k in range(1, min(M, n) + 1):
        for objs in itertools.combinations(range(M), k):
            for trks in itertools.permutations(range(n), k):
                d = np.linalg.norm(obj[list(objs)] - trk[list(trks)], axis=1)
                if np.all(d <= gate) and (k > best[0] or d.sum() < best[1] - 1e-12):
                    best = (k, float(d.sum()))
    return best


def test_assignment_is_optimal_against_brute_force():
    rng = np.random.default_rng(3)
    T, M, gate = 40, 3, 1.0
    obj = rng.uniform(0, 2.5, (T, M, 2))
    sets = [
        TrackSet(
            np.arange(n) + 10 * k,
            np.c_[p[:, 0], 0 * p[:, 0], p[:, 1], 0 * p[:, 0]],
            np.tile(np.eye(4), (n, 1, 1)),
        )
        for k in range(T)
        for n in [int(rng.integers(0, 5))]
        for p in [rng.uniform(0, 2.5, (n, 2))]
    ]
    rec = make_recording(T=T)
    rec.object_pos = obj
    rec.tracks[("robot_0", "local")] = TrackLog.from_sets(sets)
    track_of, err = plots.assign_tracks(rec, "robot_0", "local", gate=gate)
    for k in range(T):
        n_pairs, total = _brute_force(obj[k], sets[k].pos, gate)
        assert np.sum(track_of[k] >= 0) == n_pairs
        assert np.nansum(err[k]) == pytest.approx(total, abs=1e-12)
        for m in np.flatnonzero(track_of[k] >= 0):
            j = np.flatnonzero(sets[k].ids == track_of[k, m])[0]
            assert err[k, m] == pytest.approx(np.linalg.norm(obj[k, m] - sets[k].pos[j]))
        assert len(set(track_of[k][track_of[k] >= 0])) == n_pairs  # one-to-one
    nearest = plots.position_errors(rec, "robot_0", "local", method="nearest")
    for k in range(T):
        for m in range(M):
            d = np.linalg.norm(sets[k].pos - obj[k, m], axis=1)
            assert (np.isnan(nearest[k, m]) and len(d) == 0) or nearest[k, m] == d.min()


def test_position_errors_recover_known_offsets():
    rec = make_recording(T=30)
    offsets = np.array([0.1, 0.25, 0.4])
    T, M = rec.object_pos.shape[:2]
    present = np.random.default_rng(1).random((T, M)) < 0.7
    sets = []
    for k in range(T):
        p = rec.object_pos[k] + offsets[:, None] * np.array([0.6, 0.8])
        sel = np.flatnonzero(present[k])
        sets.append(
            TrackSet(
                sel + 1,
                np.c_[p[sel, 0], 0 * sel, p[sel, 1], 0 * sel],
                np.tile(np.eye(4), (len(sel), 1, 1)),
            )
        )
    rec.tracks[("robot_1", "global")] = TrackLog.from_sets(sets)
    err = plots.position_errors(rec, "robot_1", "global")
    expected = np.where(present, offsets[None, :], np.nan)
    np.testing.assert_allclose(err, expected, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="method"):
        plots.position_errors(rec, "robot_1", "global", method="best")


def test_error_over_time_lines_are_the_errors(rec, tmp_path):
    fig = plots.error_over_time_figure(rec, method="assigned")
    assert len(fig.axes) == len(rec.agents) * len(VIEWS)
    for ax, (agent, view) in zip(fig.axes, itertools.product(rec.agents, VIEWS)):
        err = plots.position_errors(rec, agent, view)
        lines = lines_by_kind(ax)["error"]
        assert len(ax.get_lines()) == len(lines) == len(rec.object_ids)
        for m, line in enumerate(lines):
            np.testing.assert_array_equal(line.get_xdata(), rec.t)
            np.testing.assert_array_equal(line.get_ydata(), err[:, m])
        # robot_1 drifts by 0.02 t, 0.01 t: its errors grow, robot_0's stay at the noise level
        if agent == "robot_1":
            late = np.nanmean(err[-20:])
            assert late > 0.2
        else:
            assert np.nanmean(err) < 0.2
    path = plots.error_over_time(rec, tmp_path / "err.png", dpi=60)
    img = read_png(path)
    assert img.shape[:2] == (round((2.4 * 4 + 0.6) * 60), round(9.2 * 60))


# ----------------------------------------------------------------------------- box plots
def sweep_rows(seed=0, n_seeds=12):
    rng = np.random.default_rng(seed)
    rows = []
    for variant, robot, view, s in itertools.product(
        ["dkcf", "dkcf-adaptive"], ["robot_0", "robot_1"], VIEWS, range(n_seeds)
    ):
        rows.append(
            {
                "variant": variant,
                "robot": robot,
                "view": view,
                "seed": s,
                "mota": float(np.round(rng.uniform(0, 1) * 4) / 4),
            }
        )
    rows.append(
        {"variant": "dkcf", "robot": "robot_0", "view": "local", "seed": 99, "mota": float("nan")}
    )  # a non-finite value is left out
    return rows


def test_boxplot_medians_are_the_data_medians(tmp_path):
    rows = sweep_rows()
    fig = plots.metric_boxplot_figure(rows, variants=["dkcf-adaptive", "dkcf"])
    assert [ax.get_title() for ax in fig.axes] == ["dkcf-adaptive", "dkcf"]
    for ax in fig.axes:
        variant = ax.get_title()
        medians = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("median:")]
        assert len(medians) == 4
        for line in medians:
            _, var, robot, view = line.get_gid().split(":")
            vals = [
                r["mota"]
                for r in rows
                if (r["variant"], r["robot"], r["view"]) == (var, robot, view)
                and np.isfinite(r["mota"])
            ]
            assert var == variant
            assert np.all(line.get_ydata() == np.median(vals))
        boxes = [p for p in ax.patches if (p.get_gid() or "").startswith("box:")]
        assert len(boxes) == 4
    img = read_png(plots.mota_boxplot(rows, tmp_path / "box.png"))
    assert img.shape[:2] == (450, round(max(4.0, 1.0 + 0.9 * 4) * 2 * 100))
    with pytest.raises(ValueError, match="no rows"):
        plots.metric_boxplot_figure([])


def test_boxplot_accepts_a_dataframe():
    pd = pytest.importorskip("pandas")
    rows = sweep_rows(1)
    a = plots.metric_boxplot_figure(rows)
    b = plots.metric_boxplot_figure(pd.DataFrame(rows))
    med = [
        [tuple(ln.get_ydata()) for ln in ax.get_lines() if "median" in (ln.get_gid() or "")]
        for fig in (a, b)
        for ax in fig.axes
    ]
    assert med[:2] == med[2:]


# ----------------------------------------------------------------------------- scene overlay
def background(H=180, W=260):
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack([xx * 255 // W, yy * 255 // H, 128 + 0 * xx], axis=-1)
    return np.clip(img + rng.integers(-20, 20, (H, W, 3)), 0, 255).astype(np.uint8)


# 20 px per metre, world origin at pixel (130, 90), world +y up = image row decreasing.
A = np.array([[20.0, 0.0, 130.0], [0.0, -20.0, 90.0]])


def test_scene_frame_overlay_at_the_mapped_pixels(rec, tmp_path):
    rgb = background()
    frame = 30
    path = plots.scene_frame(rgb, A, rec, frame, tmp_path / "scene.png")
    img = read_png(path)[..., :3]
    assert img.shape == rgb.shape  # the frame's own pixel size
    fig = plots.scene_frame_figure(rgb, A, rec, frame)
    ax = fig.axes[0]
    kinds = lines_by_kind(ax)
    sets = {a: rec.tracks[(a, "global")].at(frame) for a in rec.agents}
    assert sum(len(ln.get_xdata()) for ln in kinds["tracks"]) == sum(map(len, sets.values()))
    assert len(kinds["ellipse"]) == sum(map(len, sets.values()))
    for a, ts in sets.items():
        (line,) = [ln for ln in kinds["tracks"] if ln.get_gid() == f"tracks:{a}"]
        uv = ts.pos @ A[:, :2].T + A[:, 2]
        np.testing.assert_allclose(line.get_xydata(), uv)
        for tid, mean, cov in zip(ts.ids, ts.pos, ts.pos_cov):
            (ell,) = [ln for ln in kinds["ellipse"] if ln.get_gid() == f"ellipse:{a}:{tid}"]
            back = (ell.get_xydata() - A[:, 2]) @ np.linalg.inv(A[:, :2]).T - mean
            m2 = np.einsum("ni,ij,nj->n", back, np.linalg.inv(cov), back)
            np.testing.assert_allclose(m2, 2.0**2, rtol=1e-9)  # on the 2-sigma contour
    obj_uv = np.round(rec.object_pos[frame] @ A[:, :2].T + A[:, 2]).astype(int)
    drawn = np.abs(img.astype(int) - rgb.astype(int)).sum(axis=-1) > 60
    for u, v in obj_uv:  # a white ring is drawn around every object
        if 6 <= u < rgb.shape[1] - 6 and 6 <= v < rgb.shape[0] - 6:
            assert drawn[v - 6 : v + 7, u - 6 : u + 7].any()
    assert drawn.mean() < 0.2  # the rest of the frame is the frame
    assert (~drawn[:10, -30:]).all()  # a corner far from everything is untouched


def test_overlay_array_and_callable_mapping_agree(rec):
    rgb = background(120, 160)
    ts = {"robot_0": rec.tracks[("robot_0", "local")].at(40)}
    by_matrix = plots.overlay_array(rgb, A, ts, objects=rec.object_pos[40])
    by_fn = plots.overlay_array(
        rgb, lambda xy: xy @ A[:, :2].T + A[:, 2], ts, objects=rec.object_pos[40]
    )
    assert by_matrix.shape == rgb.shape and by_matrix.dtype == np.uint8
    np.testing.assert_array_equal(by_matrix, by_fn)
    assert (by_matrix != rgb).any()
    with pytest.raises(ValueError, match="rgb"):
        plots.overlay_figure(np.zeros((10, 10)), A, ts)
    with pytest.raises(ValueError, match="world_to_pixel"):
        plots.overlay_figure(rgb, np.eye(2), ts)
    with pytest.raises(ValueError, match="frame"):
        plots.scene_frame_figure(rgb, A, rec, len(rec.t))


def test_figures_from_a_saved_and_loaded_recording_are_identical(rec, tmp_path):
    loaded = Recording.load(rec.save(tmp_path / "rec.npz"))
    a = plots.tracks_vs_truth(rec, tmp_path / "a.png")
    b = plots.tracks_vs_truth(loaded, tmp_path / "b.png")
    np.testing.assert_array_equal(iio.imread(a), iio.imread(b))


# ----------------------------------------------------------------------------- paper-figure style
def _legend_labels(ax) -> list[str]:
    leg = ax.get_legend()
    assert leg is not None, f"panel {ax.get_title()!r} has no legend"
    return [t.get_text() for t in leg.get_texts()]


def test_tracks_vs_truth_panels_have_legends_shared_scales_and_the_arena_below(rec):
    scen = {"arena": {"size": (12.0, 10.0), "wall_thickness": 0.1,
                      "boxes": [{"center": (-2.0, 2.0), "half_size": (0.6, 0.4), "yaw": 0.3}],
                      "cylinders": [{"center": (3.0, 3.0), "radius": 0.35}]}}  # fmt: skip
    with_arena = make_recording()
    with_arena.scenario = scen
    fig = plots.tracks_vs_truth_figure(with_arena)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1
    colours = plots.robot_colors(2)
    for ax, (agent, _) in zip(axes, itertools.product(with_arena.agents, VIEWS)):
        labels = _legend_labels(ax)
        assert [f"object {oid}" for oid in with_arena.object_ids] == [
            lab for lab in labels if lab.startswith("object ")]
        assert f"{agent} path (true)" in labels and "obstacle / wall" in labels
        patches = {p.get_gid().split(":")[0] + ":" + p.get_gid().split(":")[1] for p in ax.patches}
        assert patches == {"wall:0", "wall:1", "wall:2", "wall:3", "obstacle:box",
                           "obstacle:cylinder"}  # fmt: skip
        kinds = lines_by_kind(ax)
        (robot,) = kinds["robot"]
        assert robot.get_color() == colours[with_arena.agent_index(agent)]
        # walls and obstacles under the robot path, under the truth, under the tracks
        z_patch = max(p.get_zorder() for p in ax.patches)
        assert z_patch < robot.get_zorder() < min(ln.get_zorder() for ln in kinds["truth"])
        assert max(ln.get_zorder() for ln in kinds["truth"]) < min(
            ln.get_zorder() for ln in kinds["track"])
        # the whole arena is inside the limits (x from -6.1 to 6.1)
        assert ax.get_xlim()[0] <= -6.1 and ax.get_xlim()[1] >= 6.1
    # without an arena in the recording: no patches, legend still there
    fig = plots.tracks_vs_truth_figure(rec, show_robots=False)
    ax = fig.axes[0]
    assert not ax.patches and "obstacle / wall" not in _legend_labels(ax)


def test_error_over_time_every_panel_has_a_legend_and_one_y_scale(rec):
    fig = plots.error_over_time_figure(rec)
    assert len({ax.get_ylim() for ax in fig.axes}) == 1
    assert fig.axes[0].get_ylim()[0] == 0.0
    for ax in fig.axes:
        assert _legend_labels(ax) == [f"object {oid}" for oid in rec.object_ids]


@pytest.mark.parametrize("n", [1, 2, 5, 9, 23])
def test_palettes_are_distinct_for_any_team_size(n):
    robots, objects = plots.robot_colors(n), plots.object_colors(n)
    assert len(robots) == len(set(robots)) == n and len(objects) == len(set(objects)) == n
    assert not set(robots) & set(objects)  # no robot ever takes an object's colour
    assert plots.robot_colors(n + 3)[:n] == robots  # a larger team keeps the smaller's colours


def _team_recording(n_robots: int) -> Recording:
    base = make_recording(T=40)
    agents = [f"robot_{i}" for i in range(n_robots)]
    T = len(base.t)
    tracks = {(a, v): base.tracks[("robot_0", v)] for a in agents for v in VIEWS}
    pose = np.zeros((T, n_robots, 3))
    pose[:, :, 0] = np.linspace(-4, 4, n_robots)
    return Recording(
        scenario_name="synthetic", variant="dkcf", seed=0, dt=base.dt, agents=agents, t=base.t,
        object_ids=base.object_ids, object_pos=base.object_pos, object_vel=base.object_vel,
        visible=np.ones((T, n_robots, 3), bool), true_pose=pose, pose=pose,
        pose_cov=np.tile(np.eye(3) * 0.01, (T, n_robots, 1, 1)),
        detections={a: base.detections["robot_0"] for a in agents}, tracks=tracks,
    )  # fmt: skip


def test_a_team_of_five_gets_five_distinct_colours():
    rec5 = _team_recording(5)
    fig = plots.tracks_vs_truth_figure(rec5, views=("local",))
    robot_lines = [ln for ax in fig.axes for ln in ax.get_lines()
                   if (ln.get_gid() or "").startswith("robot:")]  # fmt: skip
    assert len(robot_lines) == 5 and len({ln.get_color() for ln in robot_lines}) == 5
    obj = {ln.get_color() for ax in fig.axes for ln in ax.get_lines()
           if (ln.get_gid() or "").startswith("truth:")}  # fmt: skip
    assert not obj & {ln.get_color() for ln in robot_lines}
    fig = plots.scene_frame_figure(background(), A, rec5, 10)
    ax = fig.axes[0]
    dots = {ln.get_gid(): ln.get_color() for ln in ax.get_lines()
            if (ln.get_gid() or "").startswith("robot_dot:")}  # fmt: skip
    assert len(dots) == 5 and len(set(dots.values())) == 5
    tracks = {ln.get_gid(): ln.get_color() for ln in ax.get_lines()
              if (ln.get_gid() or "").startswith("tracks:")}  # fmt: skip
    assert all(tracks[f"tracks:{a}"] == dots[f"robot_dot:{a}"] for a in rec5.agents)


def test_scene_frame_has_a_timestamp_a_scale_bar_and_a_legend(rec):
    fig = plots.scene_frame_figure(background(), A, rec, 30)
    ax = fig.axes[0]
    (stamp,) = [t for t in ax.texts if t.get_gid() == "timestamp"]
    assert stamp.get_text() == f"t = {rec.t[30]:.1f} s"
    (bar,) = [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith("scale_bar:")]
    length = float(bar.get_gid().split(":")[1])
    # 20 px per metre (A): the bar is `length` metres long, a round length, at most W / 5
    assert np.ptp(bar.get_xdata()) == pytest.approx(20.0 * length)
    assert length in (1.0, 2.0) and 20.0 * length <= 260 / 5
    assert any(t.get_text() == f"{length:g} m" for t in ax.texts)
    labels = _legend_labels(ax)
    assert labels == [f"{a} (tracks, 2\u03c3)" for a in rec.agents] + ["object (truth)"]
    bare = plots.overlay_figure(background(), A, {}, scale_bar=False, legend=False)
    assert not bare.axes[0].texts and bare.axes[0].get_legend() is None
