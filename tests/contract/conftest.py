from __future__ import annotations

import canmatrix
import canmatrix.formats
import cantools
import pytest

from ecu_runtime.can.contract import DEFAULT_DBC, load_contract


@pytest.fixture(scope="session")
def db() -> cantools.database.Database:
    return load_contract()


@pytest.fixture(scope="session")
def cm() -> canmatrix.CanMatrix:
    """The same file read by canmatrix, a parser independent of cantools."""
    return canmatrix.formats.loadp_flat(str(DEFAULT_DBC))
