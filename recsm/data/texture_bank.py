"""A bank of real photographs used as surface textures by the flying-objects generator.

Photographs come from packages anyone can install here, found where those packages put them
(`default_sources`): OpenCV's sample images (Debian `opencv-doc`), scikit-image's bundled
single-view photographs, and the Debian wallpaper packages (`gnome-backgrounds`,
`mate-backgrounds`, `ukui-wallpapers`, `plasma-workspace-wallpapers`). Nothing is downloaded.

Data hygiene. Views of real stereo pairs with ground truth are evaluation data only: they are
never textures. Every candidate is checked against `evaluation_views.json` (Aloe, scikit-image's
Middlebury motorcycle, OpenCV's stereo samples) by the SHA-256 of its file *and* by a 64-bit
difference hash of its pixels, so a re-encoded or resized copy is refused too. Files whose names
mark them as one view of a stereo pair (left01.jpg, ...R.png) are skipped as well.

The bank on disk is a folder of PNGs (each at most `max_side` pixels on its longer side) with
`bank.json` naming every source, its hash and what was refused and why.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

from recsm_export.files.json_text import json_text
from recsm_export.files.staging import check_replaceable, commit, staging_directory

BANK_FORMAT = "recsm-texture-bank/1"
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".webp", ".bmp", ".tif", ".tiff"}
# dHash distance at or below which two images are taken to be the same picture.
SAME_PICTURE_BITS = 6
# Names that mark one view of a stereo or calibration pair (OpenCV's left01.jpg/right01.jpg, aloeL.jpg).
_PAIR_WORD = re.compile(r"^(left|right)\d*\.|[_-](left|right)\.", re.IGNORECASE)
_PAIR_LETTER = re.compile(r"[a-z0-9](L|R)\.[A-Za-z]+$")  # case matters: aloeL.jpg, not cell.png


def _named_as_pair_view(name: str) -> bool:
    return bool(_PAIR_WORD.search(name) or _PAIR_LETTER.search(name))


class EvaluationViewError(ValueError):
    """The image is (a copy of) a view of a real stereo pair with ground truth."""


@dataclass(frozen=True)
class EvaluationView:
    name: str
    sha256: str
    dhash: int


def _known_views() -> list[EvaluationView]:
    text = resources.files("recsm.data").joinpath("evaluation_views.json").read_text()
    return [EvaluationView(v["name"], v["sha256"], int(v["dhash"], 16)) for v in json.loads(text)["views"]]


EVALUATION_VIEWS: tuple[EvaluationView, ...] = tuple(_known_views())


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def difference_hash(image: np.ndarray) -> int:
    """64-bit dHash of an image (any size, grey or colour): robust to re-encoding and resizing."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    small = cv2.resize(grey.astype(np.float32), (9, 8), interpolation=cv2.INTER_AREA)
    bits = (small[:, 1:] > small[:, :-1]).ravel()
    return int(sum(1 << i for i, bit in enumerate(bits) if bit))


def _dhash_distance(a: int, b: int) -> int:
    return bin(a ^ b).count("1")


def _same_picture(code: int, others) -> bool:
    """Whether dHash `code` is within SAME_PICTURE_BITS of any of `others`."""
    return any(_dhash_distance(code, other) <= SAME_PICTURE_BITS for other in others)


def _evaluation_view_error(path: Path, sha: str, code: int | None) -> EvaluationViewError | None:
    for view in EVALUATION_VIEWS:
        if sha == view.sha256:
            return EvaluationViewError(f"{path}: is the evaluation view {view.name} (same file); evaluation data is never a texture")
    if code is None:
        return None
    for view in EVALUATION_VIEWS:
        distance = _dhash_distance(code, view.dhash)
        if distance <= SAME_PICTURE_BITS:
            return EvaluationViewError(
                f"{path}: looks like the evaluation view {view.name} (dHash {distance} bits apart); evaluation data is never a texture")
    return None


def check_not_evaluation_view(path: str | os.PathLike, image: np.ndarray | None = None) -> None:
    """Raise EvaluationViewError when `path` is a known evaluation view, by file hash or by its pixels."""
    path = Path(path)
    if image is None:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    error = _evaluation_view_error(path, file_sha256(path), None if image is None else difference_hash(image))
    if error is not None:
        raise error


def default_sources() -> list[Path]:
    """Folders of photographs from installable packages that exist on this machine."""
    candidates = [Path("/usr/share/doc/opencv-doc/examples/data"), Path("/usr/share/backgrounds"), Path("/usr/share/wallpapers")]
    try:
        import skimage

        candidates.append(Path(skimage.__file__).parent / "data")
    except ImportError:
        pass
    return [path for path in candidates if path.is_dir()]


def _candidate_files(sources: list[Path]) -> list[Path]:
    files = []
    for source in sources:
        if source.is_file():
            files.append(source)
        else:
            files.extend(p for p in sorted(source.rglob("*")) if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    return files


@dataclass
class BankEntry:
    file: str  # PNG inside the bank
    source: str
    sha256: str
    height: int
    width: int


@dataclass
class BankReport:
    out: str
    entries: list[BankEntry] = field(default_factory=list)
    refused: list[tuple[str, str]] = field(default_factory=list)  # (source, why)


def detail_score(image: np.ndarray) -> float:
    """Mean |Laplacian| of the grey image at 512 pixels wide: how much there is to match on."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    grey = cv2.resize(grey, (512, max(1, round(512 * grey.shape[0] / grey.shape[1]))), interpolation=cv2.INTER_AREA)
    return float(np.abs(cv2.Laplacian(grey, cv2.CV_32F)).mean())


def build_texture_bank(out: str | os.PathLike, sources: list[str | os.PathLike] | None = None, max_side: int = 1280,
                       min_side: int = 96, min_detail: float = 2.0,
                       exclude_banks: list[str | os.PathLike] = ()) -> BankReport:
    """Collect photographs from `sources` (files or folders; default: default_sources()) into `out`.

    Refused: evaluation views (by hash), stereo-pair views (by name), unreadable, too small or
    too smooth images (detail_score below min_detail: gradients, flat illustrations), duplicates
    of an image already taken, and every photograph of the banks in `exclude_banks` (by the
    source file's hash and by the pixels' dHash): a bank disjoint from training's, so a dev set
    textured from it shows photographs no model trained on. Raises when nothing is left.
    An existing bank at `out` is replaced only once the new one is complete.
    """
    out = Path(out)
    roots = [Path(s) for s in sources] if sources is not None else default_sources()
    missing = [str(r) for r in roots if not r.exists()]
    if missing:
        raise FileNotFoundError(f"texture source not found: {', '.join(missing)}")
    if any(Path(folder).resolve() == out.resolve() for folder in exclude_banks):
        raise ValueError(f"{out}: a bank cannot be rebuilt leaving out its own photographs; name another folder to write")
    excluded = [_BankPhotographs.read(Path(folder)) for folder in exclude_banks]
    is_bank = lambda folder: (folder / "bank.json").is_file()
    check_replaceable(out, is_bank, "a texture bank (no bank.json)")
    with staging_directory(out) as staging:
        report = _collect(roots, staging, out, max_side, min_side, min_detail, excluded)
        commit(staging, out, is_bank, "a texture bank (no bank.json)")
    return report


@dataclass(frozen=True)
class _BankPhotographs:
    """What identifies the photographs of an existing bank: its sources' file hashes and its pixels' dHashes."""

    folder: Path
    sha256: frozenset[str]
    dhashes: tuple[int, ...]

    @classmethod
    def read(cls, folder: Path) -> "_BankPhotographs":
        entries = list(_stored_images(folder))
        return cls(folder, frozenset(entry["sha256"] for entry, _ in entries),
                   tuple(difference_hash(image) for _, image in entries))

    def holds(self, sha: str, code: int) -> bool:
        return sha in self.sha256 or _same_picture(code, self.dhashes)


def _collect(roots: list[Path], staging: Path, out: Path, max_side: int, min_side: int, min_detail: float,
             excluded: list[_BankPhotographs]) -> BankReport:
    """Write the accepted photographs and bank.json into `staging`."""
    report = BankReport(out=str(out))
    in_excluded = 0
    seen_hashes: list[int] = []
    seen_sha: set[str] = set()
    for path in _candidate_files(roots):
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            report.refused.append((str(path), "unreadable by OpenCV"))
            continue
        sha, code = file_sha256(path), difference_hash(image)
        error = _evaluation_view_error(path, sha, code)
        if error is not None:
            report.refused.append((str(path), str(error)))
            continue
        holder = next((bank for bank in excluded if bank.holds(sha, code)), None)
        if holder is not None:
            report.refused.append((str(path), f"in the excluded bank {holder.folder}"))
            in_excluded += 1
            continue
        if _named_as_pair_view(path.name):
            report.refused.append((str(path), "named as one view of a stereo pair"))
            continue
        if sha in seen_sha or _same_picture(code, seen_hashes):
            report.refused.append((str(path), "duplicate of an image already in the bank"))
            continue
        h, w = image.shape[:2]
        if min(h, w) < min_side:
            report.refused.append((str(path), f"too small ({w}x{h})"))
            continue
        detail = detail_score(image)
        if detail < min_detail:
            report.refused.append((str(path), f"too smooth (detail {detail:.1f} < {min_detail})"))
            continue
        scale = min(1.0, max_side / max(h, w))
        if scale < 1.0:
            image = cv2.resize(image, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
        name = f"{len(report.entries):04d}.png"
        cv2.imwrite(str(staging / name), image)
        seen_sha.add(sha)
        seen_hashes.append(code)
        report.entries.append(BankEntry(name, str(path), sha, image.shape[0], image.shape[1]))
    if not report.entries:
        if in_excluded:
            raise ValueError(f"no usable photograph in {', '.join(map(str, roots))} that the excluded banks do not hold "
                             f"({in_excluded} are theirs): name other photographs with --source, or install another wallpaper package")
        raise ValueError(f"no usable photograph in {', '.join(map(str, roots))}; install opencv-doc, scikit-image or a wallpaper package")
    manifest = {"format": BANK_FORMAT, "max_side": max_side, "entries": [asdict(e) for e in report.entries],
                "refused": [{"source": s, "why": why} for s, why in report.refused]}
    (staging / "bank.json").write_text(json_text(manifest, indent=1))
    return report


def _read_manifest(folder: Path) -> dict:
    manifest_path = folder / "bank.json"
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{folder}: not a texture bank (no bank.json); build one with recsm-textures DIR "
                                "(recsm-train and recsm-clip --texture-bank DIR build one there too)")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("format") != BANK_FORMAT:
        raise ValueError(f"{manifest_path}: unknown texture bank format {manifest.get('format')!r}")
    return manifest


def _stored_images(folder: Path):
    """Yields (bank.json entry, BGR image) for every photograph stored in the bank at `folder`."""
    for entry in _read_manifest(folder)["entries"]:
        image = cv2.imread(str(folder / entry["file"]), cv2.IMREAD_COLOR)
        if image is None:
            raise ValueError(f"{folder / entry['file']}: missing or unreadable texture")
        yield entry, image


def ensure_texture_bank(folder: str | os.PathLike | None, log=print) -> Path:
    """The bank at `folder`, built there from the installed packages' photographs if it has none."""
    if not folder:
        raise ValueError("the flying-objects generator needs a texture bank: pass --texture-bank DIR (built there if missing)")
    folder = Path(folder)
    if not (folder / "bank.json").is_file():
        report = build_texture_bank(folder)
        log(f"texture bank: {len(report.entries)} photographs in {folder}, {len(report.refused)} files refused (bank.json says why)")
    return folder


class TextureBank:
    """Photographs in memory as RGB uint8 arrays, with the means to cut textures from them."""

    def __init__(self, images: list[np.ndarray], names: list[str] | None = None):
        if not images:
            raise ValueError("a texture bank needs at least one image")
        self.images = images
        self.names = names or [f"image {i}" for i in range(len(images))]

    def __len__(self) -> int:
        return len(self.images)

    @classmethod
    def load(cls, folder: str | os.PathLike) -> "TextureBank":
        images, names = [], []
        for entry, image in _stored_images(Path(folder)):
            images.append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))
            names.append(entry["source"])
        return cls(images, names)

    def crop(self, rng: np.random.Generator, height: int, width: int) -> np.ndarray:
        """A random crop of one photograph as a height x width texture, randomly flipped and
        colour-shifted; float32 RGB 0..255. Each texture pixel covers 0.6-2.5 photograph pixels
        (mostly minified, so detail reaches the pixel level as in a camera image)."""
        image = self.images[int(rng.integers(len(self.images)))]
        h, w = image.shape[:2]
        factor = float(np.exp(rng.uniform(np.log(0.6), np.log(2.5))))
        factor = min(factor, h / height, w / width)  # a small photograph cannot be minified as far
        ch, cw = max(2, min(h, round(height * factor))), max(2, min(w, round(width * factor)))
        y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        patch = image[y0 : y0 + ch, x0 : x0 + cw]
        interpolation = cv2.INTER_AREA if ch > height else cv2.INTER_CUBIC
        patch = cv2.resize(patch, (width, height), interpolation=interpolation).astype(np.float32)
        if rng.random() < 0.5:
            patch = patch[:, ::-1]
        if rng.random() < 0.3:
            patch = patch[::-1]
        # Hue/saturation/brightness variety so ~130 photographs give many surfaces.
        grey = patch.mean(-1, keepdims=True)
        patch = grey + (patch - grey) * rng.uniform(0.6, 1.3)
        patch = patch * rng.uniform(0.75, 1.2, 3).astype(np.float32) + rng.uniform(-20, 20)
        return np.ascontiguousarray(np.clip(patch, 0, 255))
