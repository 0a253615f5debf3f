"""LeRobot's v3.0 dataset layout as this bridge reads and writes it: paths, file sizes, bookkeeping features, and
the entries soundact adds (see the package's docstring for the whole layout)."""

from __future__ import annotations

from .. import BridgeError

CODEBASE_VERSION = "v3.0"
IMAGE_PREFIX = "observation.images."
DEFAULT_IMAGE_KEY = IMAGE_PREFIX + "wrist"
DEFAULT_STATE_KEY = "observation.state"
DEFAULT_ACTION_KEY = "action"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000  # files per chunk folder
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
AUDIO_INDEX = "audio_index"
# the store's own timestamps, per frame: LeRobot's `timestamp` must be k / fps (it looks video frames up by it), so
# an episode that starts at 0.5 s, or steps off the grid, is carried here
TIME_COLUMN = "soundact.timestamp"
AUDIO_PATTERN = "episode_{episode_index:06d}.wav"
EXPORT_AUDIO_DIR = "audio"
INFO_COLUMN = "soundact/info"
# LeRobot's per-frame bookkeeping features (lerobot.utils.constants.DEFAULT_FEATURES)
INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def pyarrow_modules():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise BridgeError("LeRobot datasets are parquet files: pip install pyarrow (or 'soundact[bridges]')") from None
    return pa, pq


def next_file(chunk: int, file: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file == CHUNKS_SIZE - 1 else (chunk, file + 1)


def have_av() -> bool:
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True
