import os
from pathlib import Path

import pytest

PROJECT = Path(__file__).resolve().parent.parent
DATA = Path(os.environ.get("SPLATRAY_DATA", PROJECT / "tests" / "data"))
SPLATS = DATA / "splats"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    if not DATA.is_dir():
        pytest.fail(f"test data not found at {DATA} (set SPLATRAY_DATA)")
    return DATA
