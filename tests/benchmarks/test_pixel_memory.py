"""``benchmarks/pixel_memory.py``: the bytes per stored frame of an image agent, exactly."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("pixel_memory", ROOT / "benchmarks" / "pixel_memory.py")
pixel_memory = importlib.util.module_from_spec(spec)
spec.loader.exec_module(pixel_memory)


def test_bytes_per_frame_are_the_keys_sizes(capsys):
    flat, split = pixel_memory.main(["--o-max", "5", "--frames", "40"])
    image, actions = 3 * 84 * 84, 5 * 6
    rest = 6 * 4 + 4 + 1 + 8  # action float32, reward float32, terminated bool, the buffer's int64 "index"
    assert flat == 2 * 4 * (image + actions) + rest  # the image as float32 in the augmented vector, at t and t + 1
    assert split == 2 * (image + 4 * actions) + rest  # the uint8 image and the float32 actions
    assert "ratio: 3.98x" in capsys.readouterr().out
