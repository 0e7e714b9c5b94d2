"""Packaging checks: package.xml, the colcon install tree, rclpy-free core."""
import ast
import filecmp
import os
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parents[2]
PKG = 'hexapod_control'
INSTALL_PREFIX = ROOT / 'install' / PKG

REQUIRED_EXEC_DEPENDS = {
    'rclpy', 'geometry_msgs', 'sensor_msgs', 'std_msgs', 'trajectory_msgs',
    'diagnostic_msgs', 'visualization_msgs', 'builtin_interfaces',
    'rosgraph_msgs', 'std_srvs', 'python3-numpy', 'python3-yaml', 'python3-matplotlib',
}
EXPECTED_SCRIPTS = {
    'ik_node', 'fk_node', 'feedforward_node', 'plant_node',
    'target', 'monitor', 'record', 'demo', 'studies', 'run_program', 'bringup', 'composed',
}
# Top-level modules that may legitimately import ROS (message conversions,
# the ROS interface contract); nodes/ and tools/ are subpackages, not globbed.
ROS_ALLOWED_MODULES = {'conversions', 'contract'}


def _console_scripts():
    """console_scripts of setup.py, read with ast (setup.py is not run)."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    specs = ast.literal_eval(value)
                    return {s.split('=', 1)[0].strip(): s.split('=', 1)[1].strip()
                            for s in specs}
    raise AssertionError('no console_scripts in setup.py')


def _data_files(subdir):
    base = ROOT / subdir
    return sorted(p.relative_to(ROOT) for p in base.rglob('*')
                  if p.is_file()
                  and not any(part.startswith('.') for part in p.relative_to(ROOT).parts)
                  and '__pycache__' not in p.parts)


def _require_install():
    if not (INSTALL_PREFIX / 'share' / PKG / 'package.xml').is_file():
        pytest.skip(f'{INSTALL_PREFIX} not built (run scripts/setup.sh / make setup)')


# ---------------------------------------------------------------- (a) ----
def test_package_xml_validates_and_lists_rosdep_keys():
    from catkin_pkg.package import parse_package

    pkg = parse_package(str(ROOT / 'package.xml'))
    pkg.validate()
    assert pkg.package_format == 3
    assert pkg.name == PKG
    assert pkg.version == '0.1.0'
    assert [str(lic) for lic in pkg.licenses] == ['Apache-2.0']
    assert [m.email for m in pkg.maintainers] == ['dev@example.com']
    assert [d.name for d in pkg.buildtool_depends] == ['ament_python']
    assert pkg.get_build_type() == 'ament_python'
    exec_depends = {d.name for d in pkg.exec_depends}
    assert REQUIRED_EXEC_DEPENDS <= exec_depends, REQUIRED_EXEC_DEPENDS - exec_depends
    assert 'python3-pytest' in {d.name for d in pkg.test_depends}


def test_setup_py_declares_the_console_scripts():
    scripts = _console_scripts()
    assert set(scripts) == EXPECTED_SCRIPTS
    for name, target in scripts.items():
        module, _, func = target.partition(':')
        assert module.startswith(PKG + '.') and func == 'main', (name, target)


# ---------------------------------------------------------------- (b) ----
@pytest.mark.parametrize('exe', sorted(EXPECTED_SCRIPTS))
def test_console_script_installed_where_ros2_run_looks(exe):
    _require_install()
    path = INSTALL_PREFIX / 'lib' / PKG / exe
    assert path.is_file(), f'{path} missing'
    assert os.access(path, os.X_OK), f'{path} not executable'


def test_ament_index_marker_installed():
    _require_install()
    marker = INSTALL_PREFIX / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG
    assert marker.is_file()
    assert filecmp.cmp(ROOT / 'package.xml', INSTALL_PREFIX / 'share' / PKG / 'package.xml',
                       shallow=False)


@pytest.mark.parametrize('subdir', ['config', 'msg_configs', 'launch'])
def test_data_files_installed(subdir):
    _require_install()
    files = _data_files(subdir)
    share = INSTALL_PREFIX / 'share' / PKG
    for rel in files:
        installed = share / rel
        assert installed.is_file(), f'{rel} not installed at {installed}'
        assert filecmp.cmp(ROOT / rel, installed, shallow=False), f'{installed} is stale'
    # and nothing deleted from the sources lingers in the install tree
    if (share / subdir).is_dir():
        extra = sorted(p.relative_to(share) for p in (share / subdir).rglob('*')
                       if p.is_file())
        assert extra == files, f'install tree has stale files: {set(extra) - set(files)}'


def test_ament_index_resolves_package_and_venv_messages():
    if not os.environ.get('AMENT_PREFIX_PATH'):
        pytest.skip('AMENT_PREFIX_PATH unset: run via scripts/test.sh (sources scripts/env.sh)')
    _require_install()
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert Path(get_package_prefix(PKG)).resolve() == INSTALL_PREFIX.resolve()
    # wheel message packages live in the venv prefix, which env.sh must add
    assert Path(get_package_share_directory('std_msgs')).is_dir()


# ---------------------------------------------------------------- (c) ----
def _core_modules():
    """The package, its top-level modules and its core subpackages (not nodes/, tools/)."""
    mods = [PKG]
    for path in sorted((ROOT / PKG).glob('*.py')):
        if path.stem != '__init__' and path.stem not in ROS_ALLOWED_MODULES:
            mods.append(f'{PKG}.{path.stem}')
    for init in sorted((ROOT / PKG).glob('*/__init__.py')):
        if init.parent.name not in ('nodes', 'tools'):
            mods.append(f'{PKG}.{init.parent.name}')
    return mods


@pytest.mark.parametrize('module', _core_modules())
def test_core_module_does_not_import_rclpy(module):
    code = (f'import sys, importlib; importlib.import_module({module!r}); '
            'bad = sorted(m for m in sys.modules if m == "rclpy" or m.startswith("rclpy.")); '
            'assert not bad, bad')
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, f'{module}:\n{proc.stdout}{proc.stderr}'


# ------------------------------------------------------------------ CI ----
def test_ci_entry_point_is_executable():
    ci = ROOT / '.ci' / 'run'
    assert ci.is_file()
    assert os.access(ci, os.X_OK)
    staged = subprocess.run(['git', 'ls-files', '-s', '.ci/run'], cwd=ROOT,
                            capture_output=True, text=True)
    if staged.returncode == 0 and staged.stdout.strip():
        assert staged.stdout.split()[0] == '100755', 'git records .ci/run without +x'


# The package's layers, lowest first: a module imports only from its own layer
# or below, and the imports form no circle.
LAYERS = (
    {'_linalg', 'timing', 'process', 'plausibility', 'brakes', 'cdr', 'model'},
    {'kinematics', 'loader', 'toolpath', 'gcode'},
    {'friction', 'dynamics', 'trajectory'},
    {'drives', 'plant', 'simulated', 'control', 'motion', 'drivecheck', 'executive', 'supervision'},
    {'contract', 'conversions'},
    {'nodes'},
    {'tools'},
)
# upward imports still to remove, each with the reason it is there
UPWARD_ALLOWED = {}


def _package_imports():
    """{module: {(imported module, private names taken, line)}} over the
    package's .py files (relative imports, also those inside functions);
    ``kin._name`` attribute reads of an imported module count as private names.
    """
    pkg = ROOT / PKG
    out = {}
    for f in sorted(pkg.rglob('*.py')):
        rel = f.relative_to(pkg).with_suffix('')
        mod = '.'.join(rel.parts[:-1] if rel.name == '__init__' else rel.parts)
        here = mod.split('.')[:-1] if rel.name != '__init__' else mod.split('.')
        tree = ast.parse(f.read_text())
        edges, aliases = set(), {}
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.level:
                base = here[:len(here) - (n.level - 1)] if n.level > 1 else here
                target = [p for p in base + (n.module.split('.') if n.module else []) if p]
                if n.module is None:                       # from . import kinematics as kin
                    for a in n.names:
                        name = '.'.join(target + [a.name])
                        edges.add((name, (), n.lineno))
                        aliases[a.asname or a.name] = name
                else:
                    private = tuple(a.name for a in n.names
                                    if a.name.startswith('_') and not a.name.startswith('__'))
                    edges.add(('.'.join(target), private, n.lineno))
        for n in ast.walk(tree):
            if (isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
                    and n.value.id in aliases and n.attr.startswith('_')
                    and not n.attr.startswith('__')):
                edges.add((aliases[n.value.id], (n.attr,), n.lineno))
        out[mod] = edges
    return out


def _layer(mod: str) -> int:
    top = mod.split('.')[0]
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    raise AssertionError(f'{mod}: in no layer of LAYERS (add it where it belongs)')


def test_imports_point_down_the_layers_without_circles_or_private_names():
    """Layers model → kinematics → dynamics/friction → drives/plant/control/motion →
    the ROS boundary (contract, conversions) → nodes → tools: every import
    points down (or stays in its layer), none forms a circle, and no module
    takes another's private names (``_x``; a private *module* such as
    ``_linalg`` is the place for shared helpers).
    """
    imports = _package_imports()
    problems = []
    graph = {m: set() for m in imports}
    for mod, edges in imports.items():
        for target, private, line in edges:
            if target not in imports:
                continue                                   # a package (nodes, tools) itself
            if target != mod:
                graph[mod].add(target)
            a, b = mod.split('.')[0], target.split('.')[0]
            if _layer(target) > _layer(mod) and (a, b) not in UPWARD_ALLOWED:
                problems.append(f'{mod}:{line} imports {target}, a higher layer')
            if private and target.split('.')[-1] != mod.split('.')[-1]:
                problems.append(f'{mod}:{line} takes private {", ".join(private)} of {target}')
    # circles: strongly connected components of more than one module
    index, low, stack, on, sccs = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    allowed_circles = [sorted(p) for p in UPWARD_ALLOWED]
    problems += [f'import circle: {" ⇄ ".join(c)}' for c in sccs if c not in allowed_circles]
    assert not problems, '\n'.join(problems)
