"""What our LeRobotDataset holds beside lerobot's own: its layouts and features, the
metadata files we add, and how an episode's source file is named in them.

The converter writes this format; training, evaluation and the flywheel read it.
"""

from __future__ import annotations

from pathlib import Path

from recorder.align import CAMERAS
from schemas import CONTROL_PERIOD_S, JOINT_NAMES
from services.observation import WRENCH_NAMES

FPS = round(1 / CONTROL_PERIOD_S)  # one frame per control tick
LAYOUTS = ("ftact", "act", "ftact_env")
EPISODES_FILE = "meta/pnr_episodes.jsonl"
DATASET_FILE = "meta/pnr_dataset.json"
ROBOT_TYPE = "ghost"
REPO_ROOT = Path(__file__).resolve().parents[1]


def source_path(path: Path) -> str:
    """An episode's source as recorded in the dataset: relative to the repository when the
    file lies inside it (the dataset stays valid in another clone), else absolute."""
    resolved = path.resolve()
    return (
        str(resolved.relative_to(REPO_ROOT))
        if resolved.is_relative_to(REPO_ROOT)
        else str(resolved)
    )


def source_file(recorded: str) -> Path:
    """The file a dataset record's `source` names (repository-relative or absolute)."""
    p = Path(recorded)
    return p if p.is_absolute() else REPO_ROOT / p


def parse_image_size(text: str) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"image size must be HxW, e.g. 480x640, not {text!r}") from None
    if not (16 <= h <= 2160 and 16 <= w <= 3840):
        raise ValueError(f"image size {h}x{w} out of range")
    return h, w


def features(layout: str, image_size: tuple[int, int]) -> dict:
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose from {', '.join(LAYOUTS)}")
    h, w = image_size
    joints = list(JOINT_NAMES)
    state = joints + list(WRENCH_NAMES) if layout == "ftact" else joints
    feats: dict = {
        "observation.state": {"dtype": "float32", "shape": (len(state),), "names": state},
    }
    if layout == "ftact_env":
        feats["observation.environment_state"] = {
            "dtype": "float32",
            "shape": (6,),
            "names": list(WRENCH_NAMES),
        }
    for cam in CAMERAS:
        feats[f"observation.images.{cam}"] = {
            "dtype": "video",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
    feats["action"] = {"dtype": "float32", "shape": (len(joints),), "names": joints}
    feats["stage"] = {"dtype": "int64", "shape": (1,), "names": ["stage"]}
    feats["stage_truth"] = {"dtype": "int64", "shape": (1,), "names": ["stage"]}
    return feats
