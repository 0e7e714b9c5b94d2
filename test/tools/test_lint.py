"""The ament linters ros2/demos runs as tests (flake8, pep257), and the
licence checks that apply here in place of ament_copyright.

flake8 runs with setup.cfg's [flake8] section: ament_flake8's configuration
with the project's departures, each with its reason there.  pep257 runs with
ament's convention and the same docstring departures.  A failure lists the
findings per file, the files with most first.  The copyright part: ament_copyright
is not on PyPI and the sources carry no per-file headers (docs/testing.md
says why), so what is checked is the LICENSE file (the Apache 2.0 text), that
package.xml and setup.py declare that licence, and that it is installed.
"""
import ast
from collections import Counter
import configparser
import filecmp
import hashlib
import importlib.metadata
import importlib.util
import logging
from pathlib import Path
import re
import xml.etree.ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = 'hexapod_control'
PATHS = [PKG, 'test', 'bench', 'setup.py', 'launch']
# ament_pep257's convention plus the departures of setup.cfg's [flake8]
# extend-ignore (D205, D400, D401: summaries may wrap over lines) and two more
# that flake8-docstrings' pep257 convention leaves out, so flake8 needs no
# entry for them: D415 is D400's rule again (question and exclamation marks
# allowed), D213 wants the summary on the line after the quotes, where PEP
# 257's examples, pydocstyle's pep257, numpy and google conventions and this
# project's docstrings have it on the first.
PEP257_ADD_IGNORE = ['D205', 'D400', 'D401', 'D213', 'D415']
FLAKE8_PLUGINS = ['flake8-builtins', 'flake8-comprehensions', 'flake8-docstrings',
                  'flake8-import-order', 'flake8-quotes']
# sha256 of apache.org's LICENSE-2.0.txt with its whitespace collapsed and
# its two URLs as http:// (copies differ in both and in nothing else)
APACHE_2_0_SHA256 = '0ffddef9e48f8a09aed5caf2d44f7ba1c1be2d9b8e0a6f693b1635b2d5566645'


def _require(module: str, what: str):
    if importlib.util.find_spec(module) is None:
        pytest.skip(f'{what} not installed (pip install -r requirements.txt -c requirements.lock)')


def _by_file(findings):
    """'path:line…' findings → a report: count per file (most first), then each finding."""
    counts = Counter(f.split(':', 1)[0] for f in findings)
    lines = [f'{n:4d}  {path}' for path, n in counts.most_common()]
    return '\n'.join([f'{len(findings)} findings in {len(counts)} files:', *lines, '', *findings])


def test_flake8(monkeypatch, capsys):
    _require('ament_flake8', 'ament_flake8')
    _require('flake8', 'flake8')
    missing = []
    for dist in FLAKE8_PLUGINS:
        try:
            importlib.metadata.distribution(dist)
        except importlib.metadata.PackageNotFoundError:
            missing.append(dist)
    if missing:
        pytest.skip(f'flake8 plugins not installed: {", ".join(missing)} (requirements.txt pins them)')
    from ament_flake8.main import main_with_errors

    monkeypatch.chdir(ROOT)           # ament_flake8 excludes the dot- and _-directories below the cwd
    rc, errors = main_with_errors(argv=['--config', str(ROOT / 'setup.cfg'), *PATHS])
    out = capsys.readouterr().out           # flake8 writes to sys.stdout.buffer: capsys, not a StringIO
    checked = re.findall(r'^\* (.+\.py)$', out, re.M)
    assert f'{PKG}/kinematics.py' in checked and 'setup.py' in checked, out[-2000:]
    assert rc == 0 and not errors, _by_file(errors)


def test_pep257(monkeypatch, capsys, caplog):
    _require('ament_pep257', 'ament_pep257')
    _require('pydocstyle', 'pydocstyle')
    from ament_pep257.main import main

    monkeypatch.chdir(ROOT)
    caplog.set_level(logging.WARNING, logger='pydocstyle.utils')    # not a line per file checked
    rc = main(argv=[*PATHS, '--add-ignore', *PEP257_ADD_IGNORE])
    out, err = capsys.readouterr()
    findings = [line for line in err.splitlines() if re.match(r'\S+\.py:', line)]
    assert f'checking {PKG}/kinematics.py' in out, out[-2000:]
    assert rc == 0 and not findings, _by_file(findings) or err


def test_setup_cfg_departs_from_ament_only_where_it_says():
    """setup.cfg's [flake8] is ament_flake8's configuration plus ignores (its
    ignores first, unchanged), a longer line and the application's import
    names; every D code it adds is ignored by test_pep257 too.
    """
    _require('ament_flake8', 'ament_flake8')
    spec = importlib.util.find_spec('ament_flake8')
    ament = configparser.ConfigParser()
    ament.read(Path(spec.origin).parent / 'configuration' / 'ament_flake8.ini')
    cfg = configparser.ConfigParser()
    cfg.read(ROOT / 'setup.cfg')
    ours, theirs = cfg['flake8'], ament['flake8']

    def codes(section):
        return [c.strip() for c in section['extend-ignore'].split(',')]
    assert codes(ours)[:len(codes(theirs))] == codes(theirs)
    extra_d = {c for c in codes(ours)[len(codes(theirs)):] if c.startswith('D')}
    assert extra_d <= set(PEP257_ADD_IGNORE), extra_d - set(PEP257_ADD_IGNORE)
    assert int(ours['max-line-length']) >= int(theirs['max-line-length'])
    assert set(ours) - set(theirs) == {'application-import-names'}
    assert all(ours[k] == theirs[k] for k in theirs if k not in ('extend-ignore', 'max-line-length'))


# -------------------------------------------------------------- licence ----

def _setup_call():
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'setup':
            return {k.arg: k.value for k in node.keywords}
    raise AssertionError('no setup() call in setup.py')


def test_license_file_is_the_apache_2_0_text():
    path = ROOT / 'LICENSE'
    assert path.is_file(), 'no LICENSE at the top of the package'
    text = ' '.join(path.read_text().split()).replace('https://', 'http://')
    assert text.startswith('Apache License Version 2.0, January 2004 http://www.apache.org/licenses/')
    assert hashlib.sha256(text.encode()).hexdigest() == APACHE_2_0_SHA256, \
        'LICENSE differs from the Apache License 2.0 text'


def test_package_xml_and_setup_py_declare_the_same_license():
    licenses = [e.text for e in ET.parse(ROOT / 'package.xml').getroot().findall('license')]
    assert licenses == ['Apache-2.0']
    assert ast.literal_eval(_setup_call()['license']) == licenses[0]


def test_license_is_installed_with_the_package():
    data_files = _setup_call()['data_files']
    share = [e for e in data_files.elts if isinstance(e, ast.Tuple)
             and isinstance(e.elts[0], ast.BinOp) and isinstance(e.elts[1], ast.List)
             and ast.unparse(e.elts[0]) == "'share/' + package_name"]
    assert share and 'LICENSE' in ast.literal_eval(share[0].elts[1]), \
        "setup.py's data_files install LICENSE in share/hexapod_control"
    installed = ROOT / 'install' / PKG / 'share' / PKG
    if not (installed / 'package.xml').is_file():
        pytest.skip(f'{installed} not built (run scripts/setup.sh / make setup)')
    assert filecmp.cmp(ROOT / 'LICENSE', installed / 'LICENSE', shallow=False)
