"""The file formats are documented inside the repository (docs/), and those copies are
the binding contracts in ../shared/ word for word wherever ../shared/ is present."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
CONTRACTS = ("SESSION_FORMAT.md", "RESULT_FORMAT.md")


@pytest.mark.parametrize("name", CONTRACTS)
def test_contract_is_documented_in_the_repository(name: str) -> None:
    text = (ROOT / "docs" / name).read_text(encoding="utf-8")
    assert text.startswith("# ") and "dynid." in text


@pytest.mark.parametrize("name", CONTRACTS)
def test_documented_contract_equals_the_shared_one(name: str) -> None:
    shared = SHARED / name
    if not shared.is_file():
        pytest.skip(f"no {shared} beside this checkout")
    assert (ROOT / "docs" / name).read_bytes() == shared.read_bytes(), (
        f"docs/{name} differs from {shared}: copy the contract over"
    )
