"""The README's "Where we differ from the paper" is what the runs give today (regenerated, compared)."""
import pathlib

from sim_bridge.reproduce import DIFFER_START, differences_markdown, readme_differences

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def test_readme_differences_are_regenerated_equal():
    text = README.read_text(encoding="utf-8")
    block = readme_differences(text)
    assert block.startswith(DIFFER_START), "README.md has no generated differences block"
    assert block == differences_markdown(), ("README.md's differences are stale: replace the block with "
                                             "sim_bridge.reproduce.differences_markdown()")
    # The experiments' default is the combination of readings that fits Tables 2-4 best (the block ranks them all).
    assert "Of the 48 combinations `default` fits the paper best (" in block
