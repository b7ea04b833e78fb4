"""The README's reading examples run as written on a build in ``out/zod-sam`` (here: the small session build,
whose configs are named after its smaller sizes: the examples' default names are read as those)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from helpers import CHECKOUT, SMALL_SHORT_SIDE, SMALL_SQUARE, require_checkout

require_checkout("README.md")
README = CHECKOUT / "README.md"
#: README sections whose python blocks are run, in order, as one script.
SECTIONS = ("Use the dataset",)


def section_code(text: str, heading: str) -> list[str]:
    """The python code blocks of the ``### heading`` section (up to the next heading)."""
    match = re.search(rf"^### {re.escape(heading)}\n(.*?)(?=^#)", text, flags=re.S | re.M)
    assert match, f"README has no section {heading!r}"
    return re.findall(r"^```python\n(.*?)^```", match.group(1), flags=re.S | re.M)


def test_reading_examples_run_as_written(built_zod_sam, tmp_path):
    out, _ = built_zod_sam
    text = README.read_text(encoding="utf-8")
    blocks = [block for heading in SECTIONS for block in section_code(text, heading)]
    assert len(blocks) >= 4  # load_dataset, label info, with_torch_images + collate, streaming
    script = "\n".join(blocks)
    # load_dataset reads Parquet folders by their real names (only zod-sam's own readers map the default
    # names to a folder's configs): the default build's names stand for the small build's here
    script = script.replace('"frames-384"', f'"{SMALL_SQUARE}"').replace('"frames-768"', f'"{SMALL_SHORT_SIDE}"')
    for needed in ("load_dataset(", "with_torch_images(", "collate_fn=collate_rows", "streaming=True", "label_info()"):
        assert needed in script, needed
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "zod-sam").symlink_to(out)  # the README's path
    env = {**os.environ, "HF_DATASETS_CACHE": str(tmp_path / "hf"), "HF_HUB_OFFLINE": "1"}
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    printed = done.stdout.strip().splitlines()[-1]  # the streaming example's row
    assert re.fullmatch(r"\d{6} torch\.Size\(\[3, \d+, \d+\]\) torch\.Size\(\[\d+, 5\]\)", printed), printed
