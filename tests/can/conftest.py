from __future__ import annotations

import cantools
import pytest

from ecu_runtime.can.contract import load_contract


@pytest.fixture(scope="session")
def db() -> cantools.database.Database:
    return load_contract()
