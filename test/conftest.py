"""Fixtures of the whole suite; plain helpers live in ``_helpers`` (core) and
``ros_helpers`` (processes, the probe), importable from every test folder."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _helpers import MACHINE_FILE, make_model  # noqa: E402 (the path above first)


@pytest.fixture(scope='session')
def model():
    """The shipped machine (config/hexapod.yaml)."""
    from hexapod_control.model import HexapodModel
    return HexapodModel.from_yaml(MACHINE_FILE)


@pytest.fixture(scope='session', params=['US', 'SU', 'SS'])
def layout_model(request):
    """The shipped machine in each joint layout."""
    return make_model(request.param)


@pytest.fixture
def launcher(request):
    """Starts installed executables; stops every one of them after the test."""
    from ros_helpers import Launcher
    la = Launcher()
    request.addfinalizer(la.shutdown)
    return la


@pytest.fixture(scope='module')
def module_launcher(request):
    """A launcher shared by the tests of one module."""
    from ros_helpers import Launcher
    la = Launcher()
    request.addfinalizer(la.shutdown)
    return la


@pytest.fixture
def probe():
    """A probe node in a private Context, closed after the test."""
    from ros_helpers import Probe
    p = Probe()
    yield p
    p.close()


@pytest.fixture(scope='module')
def module_probe():
    """A probe shared by the tests of one module."""
    from ros_helpers import Probe
    p = Probe()
    yield p
    p.close()
