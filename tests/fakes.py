"""Small datasets built in a test's folder: fast, and present on every machine."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def fake_tum(root: Path, frames: int = 5, rate_hz: float = 30.0, size: tuple[int, int] = (6, 4)) -> Path:
    """A TUM RGB-D folder with tiny images and a ground truth on a helix."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    stamps = [100.0 + i / rate_hz for i in range(frames)]
    w, h = size
    for name in ("rgb", "depth"):
        lines = [f"# {name}", "# timestamp filename"]
        for t in stamps:
            lines.append(f"{t:.6f} {name}/{t:.6f}.png")
            img = np.zeros((h, w, 3), np.uint8) if name == "rgb" else np.full((h, w), 5000, np.uint16)
            cv2.imwrite(str(root / name / f"{t:.6f}.png"), img)
        (root / f"{name}.txt").write_text("\n".join(lines) + "\n")
    (root / "groundtruth.txt").write_text(  # a helix: not collinear, so SE(3) alignment is defined
        "".join(f"{t:.6f} {np.cos(0.2 * i):.6f} {np.sin(0.2 * i):.6f} {0.01 * i:.6f} 0 0 0 1\n"
                for i, t in enumerate(stamps)))
    return root
