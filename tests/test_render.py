"""``darl render``: the PNG, the offline HTML replay (checked in headless Chromium), errors."""

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from darl.viz import render

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# console lines that come from the software-WebGL browser itself, not from the page
BENIGN_CONSOLE = ("GL Driver Message", "willReadFrequently", "software WebGL")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Scripted evader vs the experts, seed 0 (ends by collision after ~76 steps)."""
    out = tmp_path_factory.mktemp("render")
    return render.render_episode("scripted", "experts", seed=0, out_dir=out)


def _image(path):
    import matplotlib.image

    img = matplotlib.image.imread(str(path))
    return np.asarray(img[..., :3] * 255, dtype=np.uint8) if img.dtype != np.uint8 else img[..., :3]


def _assert_not_blank(img, min_colours=20):
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    assert img.std() > 10.0, "image is (nearly) uniform"
    colours = np.unique(img.reshape(-1, 3) // 16, axis=0)
    assert len(colours) >= min_colours, f"only {len(colours)} distinct colours"


def test_outcome_and_files(rendered):
    assert rendered["png"].name == "episode.png" and rendered["html"].name == "episode.html"
    assert rendered["result"] in ("failure", "partial", "success")
    assert 0 < rendered["length"] <= 1024
    assert rendered["duration_s"] == pytest.approx(12.0 * rendered["length"])  # 12 s per step
    assert rendered["frames"] <= render.MAX_FRAMES
    assert rendered["stride"] == 1 and rendered["frames"] == rendered["length"] + 1
    assert not list(rendered["html"].parent.glob("*.tmp")), "temporary files left behind"


def test_png_not_blank(rendered):
    _assert_not_blank(_image(rendered["png"]))


def test_html_is_self_contained(rendered):
    html = rendered["html"].read_text(encoding="utf-8")
    tags = re.findall(r"<script[^>]*>", html)
    assert tags and all("src" not in t for t in tags), tags
    markup = re.sub(r"<script[^>]*>.*?</script>", "", html, flags=re.S)
    assert "<link" not in markup and "<iframe" not in markup
    assert not re.search(r"(src|href)\s*=", markup), "external resource in the page markup"
    assert "Plotly.newPlot" in html and 'id="darl-episode"' in html
    assert 1e5 < len(html) < 8e6  # plotly.js (~4.8 MB) + the episode


def test_replay_assets_load_through_importlib_resources(rendered):
    """The page and the app are package data (``darl/viz/assets/``, listed under
    ``[tool.setuptools.package-data]``), found through ``importlib.resources``; the written
    page is the template with the app script inlined and every placeholder filled in."""
    from importlib import resources

    assets = resources.files("darl.viz") / "assets"
    for name in render.ASSETS:
        assert (assets / name).is_file(), name
        assert render.asset(name) == (assets / name).read_text(encoding="utf-8")
    page, app = render.asset("replay.html"), render.asset("replay.js")
    for hole in ("__TITLE__", "__PLOT__", "__DATA__", "__APP__"):
        assert page.count(hole) == 1, hole
    assert "Plotly.react" in app and 'getElementById("darl-episode")' in app
    html = rendered["html"].read_text(encoding="utf-8")
    assert app in html and html.startswith(page[: page.index("__TITLE__")])
    assert not any(h in html for h in ("__TITLE__", "__PLOT__", "__DATA__", "__APP__"))
    with pytest.raises(ValueError, match="unknown replay asset"):
        render.asset("../render.py")


def test_frames_and_stride():
    assert render.default_stride(77) == 1
    assert render.default_stride(1025) == 4
    assert len(render.frame_steps(1025, render.default_stride(1025))) <= render.MAX_FRAMES
    assert render.frame_steps(10, 4).tolist() == [0, 4, 8, 9]
    assert render.frame_steps(9, 4).tolist() == [0, 4, 8]
    with pytest.raises(ValueError, match="stride"):
        render.frame_steps(10, 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"evader_spec": "nope"}, r"unknown evader 'nope'; allowed: scripted"),
        ({"adversary_spec": "nobody"}, r"unknown adversaries 'nobody'; allowed: experts"),
        ({"protocol": "exam"}, r"unknown protocol 'exam'; allowed: test, train"),
        ({"stride": 0}, r"stride must be an integer >= 1"),
    ],
)
def test_bad_arguments(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        render.render_episode(out_dir=tmp_path, **kwargs)
    assert not (tmp_path / "episode.html").exists()


def test_cli_help_lists_match_the_modules():
    from darl.cli import render as cli_render
    from darl.evaluate import players

    assert cli_render.EVADER_SPECS == players.EVADER_SPECS
    assert cli_render.ADVERSARY_SPECS == players.ADVERSARY_SPECS
    assert cli_render.PROTOCOLS == render.PROTOCOLS
    assert cli_render.MAX_FRAMES == render.MAX_FRAMES


def test_cli_errors(tmp_path, capsys):
    from darl.cli import main

    assert main(["render", "--evader", "bogus", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "darl: error: unknown evader 'bogus'" in err and "module:callable" in err
    assert main(["render", "--adversaries", "no_such_mod_q:make", "--out", str(tmp_path)]) == 2
    assert "cannot import module 'no_such_mod_q'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["render", "--stride", "0"])
    assert e.value.code == 2
    assert "--stride must be an integer >= 1" in capsys.readouterr().err


def _chromium(tmp_path: Path, url: str, *mode: str) -> subprocess.CompletedProcess:
    profile = tmp_path / f"profile-{len(list(tmp_path.glob('profile-*')))}"
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--enable-unsafe-swiftshader",  # software WebGL for the 3D scene, trusted local file
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={profile}",
        "--enable-logging=stderr",
        "--v=0",
        "--window-size=1400,800",
        "--virtual-time-budget=6000",
        *mode,
        url,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180, cwd=tmp_path)


def _page_errors(stderr: str) -> list[str]:
    lines = [ln for ln in stderr.splitlines() if ":CONSOLE" in ln]
    return [ln for ln in lines if not any(b in ln for b in BENIGN_CONSOLE)]


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium)")
def test_html_replay_in_headless_chromium(rendered, tmp_path):
    url = rendered["html"].resolve().as_uri()
    last = rendered["frames"] - 1

    # playing (at 4x, from a few frames before the end) reaches the last frame, no page errors
    run = _chromium(tmp_path, f"{url}#frame={max(last - 8, 0)}&play&speed=4", "--dump-dom")
    assert run.returncode == 0, run.stderr[-2000:]
    assert _page_errors(run.stderr) == []
    body = re.search(r"<body([^>]*)>", run.stdout).group(1)
    assert 'data-ready="1"' in body, run.stdout[:2000]
    assert f'data-frame="{last}"' in body
    assert re.search(r'<pre id="darl-errors"></pre>', run.stdout), "page reported errors"
    assert "END: " in run.stdout

    # a mid-episode frame renders to a non-blank screenshot
    shot = tmp_path / "screenshot.png"
    run = _chromium(tmp_path, f"{url}#frame={last // 2}", f"--screenshot={shot}")
    assert run.returncode == 0, run.stderr[-2000:]
    assert _page_errors(run.stderr) == []
    img = _image(shot)
    _assert_not_blank(img, min_colours=30)
    # the evader's colour (#1f77b4) and the heat map's dark empty bins are both drawn
    blue = np.all(np.abs(img.astype(int) - [31, 119, 180]) < 30, axis=-1)
    dark = np.all(img < 20, axis=-1)
    assert blue.sum() > 50 and dark.sum() > 5000


def test_cli_passes_options(tmp_path, capsys, monkeypatch):
    from darl.cli import main

    seen = {}

    def fake(evader, adversaries, **kw):
        seen.update(kw, evader=evader, adversaries=adversaries)
        return dict(
            kw,
            png=tmp_path / "episode.png",
            html=tmp_path / "episode.html",
            result="success",
            cause="goal",
            length=10,
            duration_s=150.0,
            closest_approach=5.0,
            frames=6,
            evader=evader,
            adversaries=adversaries,
            evader_return=1.0,
            evader_delta_v=0.1,
            evader_actions=kw["evader_actions"],
        )

    monkeypatch.setattr(render, "render_episode", fake)
    argv = ["render", "--evader", "scripted", "--adversaries", "zero", "--seed", "7"]
    argv += ["--out", str(tmp_path), "--protocol", "train", "--stride", "2", "--preset", "smoke"]
    assert main(argv) == 0
    want = dict(
        evader="scripted",
        adversaries="zero",
        seed=7,
        out_dir=tmp_path,
        protocol="train",
        stride=2,
        preset="smoke",
        evader_actions="sample",
        controller=None,
    )
    assert seen == want
    assert main(argv + ["--evader-actions", "mean", "--controller", str(tmp_path)]) == 0
    assert seen == want | dict(evader_actions="mean", controller=tmp_path)
    out = capsys.readouterr().out
    assert "success (goal) after 10 steps" in out and "episode.html" in out


def test_preset_world(tmp_path, monkeypatch):
    """``preset`` picks that config's world (smoke: 6 x 6 histogram) for either protocol."""
    from darl.runfmt.config import load_config

    seen = []

    class Stop(Exception):
        pass

    def capture(evader, adversaries, params, seed):
        seen.append(params)
        raise Stop

    monkeypatch.setattr(render, "play_episode", capture)
    cfg = load_config("smoke")
    for protocol, want in (("test", cfg.stage2_test_env()), ("train", cfg.stage2_env())):
        with pytest.raises(Stop):
            render.render_episode("scripted", out_dir=tmp_path, protocol=protocol, preset="smoke")
        assert seen[-1] == want and seen[-1].histogram_bins == 6
