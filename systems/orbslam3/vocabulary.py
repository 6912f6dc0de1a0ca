"""DBoW2 ORB vocabulary: train one offline from a sequence's own frames.

ORB-SLAM3 needs a bag-of-words vocabulary before it sees its first frame. The
published ORBvoc.txt is downloaded from GitHub, which a test machine cannot do,
so the adapter trains a small one (k=10, L=4 by default) from the images it is
about to track. The text format is DBoW2's: a header ``k L scoring weighting``
(0 0 = L1 norm, TF-IDF), then one node per line in breadth-first order,
``parent is_leaf d0 .. d31 weight``. ORB-SLAM3's loader reads until EOF and
turns a trailing newline into a bogus node, so the file must not end in one.
A leaf weight of 0 makes a frame's bag-of-words vector all zeros and breaks
relocalisation, so IDF weights are smoothed to stay positive.
"""

from __future__ import annotations

import hashlib
import os
import tarfile
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from pytest_slamsqueeze.core.progress import report as report_progress

_POPCOUNT = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)


@dataclass
class _Node:
    parent: int
    descriptor: np.ndarray
    is_leaf: bool
    depth: int
    members: np.ndarray | None = None
    weight: float = 0.0


def hamming(desc: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Hamming distance of every descriptor (N, 32) to every center (k, 32)."""
    out = np.empty((desc.shape[0], centers.shape[0]), dtype=np.int32)
    for j, c in enumerate(centers):
        out[:, j] = _POPCOUNT[np.bitwise_xor(desc, c)].sum(axis=1, dtype=np.int32)
    return out


def _majority(desc: np.ndarray) -> np.ndarray:
    bits = np.unpackbits(desc, axis=1)
    return np.packbits(bits.sum(axis=0) * 2 >= desc.shape[0]).astype(np.uint8)


def _seed(desc: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding in Hamming space, as DBoW2 does."""
    centers = [desc[rng.integers(desc.shape[0])]]
    dmin = hamming(desc, np.asarray(centers))[:, 0].astype(np.float64)
    while len(centers) < k:
        p = dmin**2
        total = p.sum()
        if total <= 0:
            break
        idx = rng.choice(desc.shape[0], p=p / total)
        centers.append(desc[idx])
        dmin = np.minimum(dmin, hamming(desc, desc[idx : idx + 1])[:, 0])
    return np.asarray(centers, dtype=np.uint8)


def _kmajority(desc: np.ndarray, k: int, rng: np.random.Generator, iters: int = 10) -> list[np.ndarray]:
    if desc.shape[0] <= k:
        return [np.array([i]) for i in range(desc.shape[0])]
    centers = _seed(desc, k, rng)
    assign = np.full(desc.shape[0], -1)
    for _ in range(iters):
        new = np.argmin(hamming(desc, centers), axis=1)
        if np.array_equal(new, assign):
            break
        assign = new
        centers = np.asarray(
            [_majority(desc[assign == j]) if np.any(assign == j) else centers[j] for j in range(len(centers))],
            dtype=np.uint8,
        )
    return [np.flatnonzero(assign == j) for j in range(len(centers)) if np.any(assign == j)]


def train(descriptors_per_image: Sequence[np.ndarray], k: int = 10, levels: int = 4, seed: int = 0) -> list[_Node]:
    """Build the vocabulary tree; node 0 is the root, the rest in BFS order."""
    per_image = [d for d in descriptors_per_image if d is not None and len(d)]
    if not per_image:
        raise ValueError("no ORB descriptors found in the training images")
    desc = np.concatenate(per_image).astype(np.uint8)
    owner = np.concatenate([np.full(len(d), i) for i, d in enumerate(per_image)])
    rng = np.random.default_rng(seed)
    nodes = [_Node(parent=-1, descriptor=np.zeros(32, np.uint8), is_leaf=False, depth=0, members=np.arange(len(desc)))]
    queue = [0]
    while queue:
        nid = queue.pop(0)
        node = nodes[nid]
        members = node.members
        node.members = None
        if node.depth >= levels or members is None:
            continue
        first = len(nodes)
        for group in _kmajority(desc[members], k, rng):
            sub = members[group]
            child = _Node(parent=nid, descriptor=_majority(desc[sub]), is_leaf=False, depth=node.depth + 1, members=sub)
            nodes.append(child)
        for c in range(first, len(nodes)):
            cm = nodes[c].members
            if nodes[c].depth >= levels or cm is None or len(cm) <= 1:
                nodes[c].is_leaf = True
                images_with_word = len(np.unique(owner[cm])) if cm is not None else 0
                nodes[c].weight = float(np.log((len(per_image) + 1.0) / max(images_with_word, 1)))
                nodes[c].members = None
            else:
                queue.append(c)
    return nodes


def to_text(nodes: list[_Node], k: int, levels: int) -> str:
    lines = [f"{k} {levels} 0 0"]
    for node in nodes[1:]:
        d = " ".join(str(int(b)) for b in node.descriptor)
        lines.append(f"{node.parent} {1 if node.is_leaf else 0} {d} {node.weight:.6f}")
    return "\n".join(lines)


def orb_descriptors(images: Iterable[np.ndarray], n_features: int = 1000) -> list[np.ndarray]:
    import cv2

    orb = cv2.ORB_create(nfeatures=n_features)
    out = []
    for img in images:
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        _, d = orb.detectAndCompute(img, None)
        if d is not None:
            out.append(d)
    return out


def images_key(paths: Sequence[Path], k: int, levels: int) -> str:
    """Cache key of a vocabulary: the training images (names and sizes) and k, L."""
    h = hashlib.sha256(f"k{k}L{levels}".encode())
    for p in paths:
        st = os.stat(p)
        h.update(f"{Path(p).name}:{st.st_size}\n".encode())
    return h.hexdigest()[:16]


def train_file(image_paths: Sequence[Path], out: Path, k: int = 10, levels: int = 4, max_images: int = 200) -> Path:
    """Train from up to ``max_images`` evenly spaced images and write ``out`` atomically."""
    import cv2

    paths = list(image_paths)
    if len(paths) > max_images:
        paths = [paths[i] for i in np.linspace(0, len(paths) - 1, max_images).astype(int)]
    def read(paths: list[Path]) -> Iterable[np.ndarray]:
        for n, p in enumerate(paths, 1):
            img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            report_progress("training the ORB vocabulary (images)", n, len(paths))
            if img is not None:
                yield img

    nodes = train(orb_descriptors(read(paths)), k=k, levels=levels)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + f".part{os.getpid()}")
    tmp.write_text(to_text(nodes, k, levels))
    os.replace(tmp, out)
    return out


# --------------------------------------------------------------------------- the published vocabulary

#: ORB-SLAM3's own vocabulary (DBoW2, k=10, L=6), as its repository publishes it
ORBVOC_URL = "https://github.com/UZ-SLAMLab/ORB_SLAM3/raw/master/Vocabulary/ORBvoc.txt.tar.gz"
ORBVOC_SHA1 = "ad82cc2a05da116bf211192e4748024a19b7606e"  # of the .tar.gz


class VocabularyDownloadError(RuntimeError):
    """The download failed or did not match its checksum; nothing was installed."""


def download_orbvoc(dest: Path, url: str = ORBVOC_URL, sha1: str = ORBVOC_SHA1, timeout_s: float = 60.0) -> Path:
    """Fetch the published ORBvoc.txt.tar.gz, check its SHA-1, and install ORBvoc.txt at ``dest``.

    The archive is hashed as it streams to a temporary file beside ``dest``;
    only an archive with the expected hash is unpacked, and ``dest`` appears
    atomically, so a cut download or a tampered file never becomes a vocabulary.
    """
    import urllib.request  # here, not at the top: the runner imports this module and never downloads

    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(suffix=".tar.gz", dir=dest.parent)
    tmp = Path(tmp_name)
    part = dest.with_suffix(f".part{os.getpid()}")
    digest = hashlib.sha1()
    try:
        try:
            with os.fdopen(fd, "wb") as out, urllib.request.urlopen(url, timeout=timeout_s) as response:
                while chunk := response.read(1 << 20):
                    digest.update(chunk)
                    out.write(chunk)
        except OSError as exc:  # URLError, HTTPError, timeouts are all OSErrors
            raise VocabularyDownloadError(f"cannot download the ORB vocabulary from {url}: {exc}") from None
        if digest.hexdigest() != sha1:
            raise VocabularyDownloadError(f"ORB vocabulary from {url}: SHA-1 {digest.hexdigest()} does not match "
                                          f"the expected {sha1}; not installed")
        try:
            with tarfile.open(tmp, "r:gz") as tar:
                member = next((m for m in tar.getmembers() if m.isfile() and m.name.endswith("ORBvoc.txt")), None)
                if member is None:
                    raise VocabularyDownloadError(f"{url}: the archive holds no ORBvoc.txt")
                with tar.extractfile(member) as src, open(part, "wb") as dst:  # type: ignore[union-attr]
                    while chunk := src.read(1 << 20):
                        dst.write(chunk)
        except tarfile.TarError as exc:
            raise VocabularyDownloadError(f"{url}: not a gzip tar archive ({exc})") from None
        os.replace(part, dest)
        return dest
    finally:
        tmp.unlink(missing_ok=True)
        part.unlink(missing_ok=True)
