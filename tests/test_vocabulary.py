"""ORB vocabularies: the trained one's format, and the download of the published one (from 127.0.0.1)."""

from __future__ import annotations

import hashlib
import http.server
import io
import tarfile
import threading
from pathlib import Path

import numpy as np
import pytest

from pytest_slamsqueeze.systems.orbslam3 import vocabulary as voc


def test_trained_vocabulary_has_dbow2_text_format():
    rng = np.random.default_rng(1)
    images = [rng.integers(0, 256, size=(200, 32), dtype=np.uint8) for _ in range(4)]
    nodes = voc.train(images, k=4, levels=3)
    text = voc.to_text(nodes, 4, 3)
    assert not text.endswith("\n"), "a trailing newline becomes a bogus node in ORB-SLAM3's loader"
    lines = text.split("\n")
    assert lines[0] == "4 3 0 0"
    parents_seen = {0}
    for n, line in enumerate(lines[1:], start=1):
        parts = line.split()
        assert len(parts) == 35, line  # parent, is_leaf, 32 descriptor bytes, weight
        parent, leaf, weight = int(parts[0]), int(parts[1]), float(parts[-1])
        assert parent in parents_seen, "a node must come after its parent (breadth-first)"
        assert all(0 <= int(b) <= 255 for b in parts[2:34])
        if leaf:
            assert weight > 0, "a zero leaf weight zeroes bag-of-words vectors"
        parents_seen.add(n)
    assert sum(int(l.split()[1]) for l in lines[1:]) > 16


def _serve(payload: bytes):
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            if self.path != "/ORBvoc.txt.tar.gz":
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            self.wfile.write(payload)

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server, f"http://127.0.0.1:{server.server_address[1]}"


@pytest.fixture
def archive():
    body = b"10 6 0 0\n0 0 " + b" ".join(b"7" for _ in range(32)) + b" 0"
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        info = tarfile.TarInfo("Vocabulary/ORBvoc.txt")
        info.size = len(body)
        tar.addfile(info, io.BytesIO(body))
    return buf.getvalue(), body


def test_download_checks_the_sha1_and_installs_the_vocabulary(tmp_path, archive):
    payload, body = archive
    server, base = _serve(payload)
    try:
        dest = voc.download_orbvoc(tmp_path / "cache" / "ORBvoc.txt", f"{base}/ORBvoc.txt.tar.gz",
                                   hashlib.sha1(payload).hexdigest())
        assert dest.read_bytes() == body
        with pytest.raises(voc.VocabularyDownloadError, match="does not match the expected 0000"):
            voc.download_orbvoc(tmp_path / "bad" / "ORBvoc.txt", f"{base}/ORBvoc.txt.tar.gz", "0" * 40)
        assert not (tmp_path / "bad" / "ORBvoc.txt").exists()
        assert list((tmp_path / "bad").iterdir()) == [], "a failed download must leave nothing behind"
        with pytest.raises(voc.VocabularyDownloadError, match="404"):
            voc.download_orbvoc(tmp_path / "missing" / "ORBvoc.txt", f"{base}/nothing.tar.gz", "0" * 40)
    finally:
        server.shutdown()


def test_adapter_downloads_once_when_asked(tmp_path, archive, monkeypatch, e2e_data):
    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.systems.orbslam3.adapter import OrbSlam3

    payload, body = archive
    server, base = _serve(payload)
    monkeypatch.setenv("PYORBSLAM3_CACHE", str(tmp_path / "pyorbslam3"))
    monkeypatch.setenv("SLAMSQUEEZE_ORB_VOCABULARY", "download")
    monkeypatch.setenv("SLAMSQUEEZE_ORB_VOCABULARY_URL", f"{base}/ORBvoc.txt.tar.gz")
    monkeypatch.setenv("SLAMSQUEEZE_ORB_VOCABULARY_SHA1", hashlib.sha1(payload).hexdigest())
    try:
        seq = open_dataset(e2e_data.kind, e2e_data.path)
        opts = OrbSlam3().prepare(seq, seq.select(0, 10), e2e_data.sensor, tmp_path / "cache")
        assert Path(opts["vocabulary"]).read_bytes() == body
        assert opts["vocabulary_source"].startswith("downloaded ORBvoc.txt from http://127.0.0.1:")
        server.shutdown()  # the second time it is cached: no server needed
        again = OrbSlam3().prepare(seq, seq.select(0, 10), e2e_data.sensor, tmp_path / "cache")
        assert again["vocabulary_source"].startswith("cached ORBvoc.txt")
    finally:
        server.shutdown()


def test_training_images_are_never_the_evaluated_frames(tmp_path, monkeypatch):
    """Out of sample: another synthetic seed, or a recording's frames outside the selection."""
    from types import SimpleNamespace

    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.datasets.base import FrameRef
    from pytest_slamsqueeze.datasets.synthetic import render
    from pytest_slamsqueeze.systems.orbslam3 import adapter

    monkeypatch.setattr(adapter, "TRAINING_FRAMES", 4)
    seq = open_dataset("synthetic", render(tmp_path / "seq", frames=6, seed=3, width=64, height=48))
    images, where = adapter.training_images(seq, seq.frames, tmp_path / "cache")
    assert len(images) == 4 and "synthetic seed 1003" in where and "evaluated sequence is seed 3" in where
    evaluated = {p.resolve() for f in seq.frames for p in f.paths.values()}
    assert not evaluated & {Path(p).resolve() for p in images}

    frames = [FrameRef(i, i * 0.05, {"cam0": tmp_path / f"{i}.png"}) for i in range(300)]
    rec = SimpleNamespace(kind="euroc", root=tmp_path / "rec", frames=frames)
    images, where = adapter.training_images(rec, frames[100:200], tmp_path / "cache")
    assert len(images) == 200 and "outside the evaluated selection (frames 100..199" in where
    assert frames[150].paths["cam0"] not in images
    images, where = adapter.training_images(rec, frames[10:290], tmp_path / "cache")
    assert len(images) == 300 and "IN SAMPLE" in where


def test_tables_name_the_trained_vocabulary_under_the_table():
    from pytest_slamsqueeze.reporting.tables import render_text, tables

    cell = {"key": "orbslam3-stereo-synthetic-deadline", "system": "orbslam3", "dataset": "synthetic:x",
            "column": "deadline", "entry": "0/0.010/0.012 [500]", "labels": {"sensor": "stereo", "experiment": "E1"},
            "run_results": [{"system_info": {"vocabulary_source": "trained k=10 L=4 from 200 frames of synthetic "
                                                                  "seed 1000"}}]}
    text = render_text(tables([cell])[0])
    assert text.splitlines()[-1] == "vocabulary of orbslam3 stereo: trained k=10 L=4 from 200 frames of synthetic seed 1000"
