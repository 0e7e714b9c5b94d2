"""The documentation: generated files current, links that resolve, the README
within its brief, the paper's numbers in docs/equations.md equal to the
machine file and the code, no measurements in parameter descriptions.
"""
from pathlib import Path
import re

import numpy as np
import pytest

from hexapod_control.contract import load_contract
from hexapod_control.tools import gen_docs

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / 'README.md'
DOCS = ROOT / 'docs'
# Written on other branches (safety, G-code, motion planning): links to them
# may dangle until those are merged.
PENDING = {'docs/safety.md', 'docs/gcode.md', 'docs/motion.md'}


def _markdown_files():
    return [README, *sorted(DOCS.rglob('*.md'))]


def test_generated_docs_are_current():
    """docs/parameters.md, docs/topics.md and the README's tables are what
    gen_docs makes of the parameter specs, the params files and the contract.
    """
    stale = [str(p.relative_to(ROOT)) for p, text in gen_docs.generate().items()
             if not p.is_file() or p.read_text() != text]
    assert not stale, f'run `{gen_docs.REGENERATE}` and commit: {stale}'


def test_check_mode_reports_a_stale_file(tmp_path, monkeypatch, capsys):
    """--check exits 1 and names the file when a generated file differs."""
    for rel in ('README.md', 'docs/parameters.md', 'docs/topics.md'):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text((ROOT / rel).read_text())
    (tmp_path / 'config').symlink_to(ROOT / 'config')
    monkeypatch.setattr(gen_docs, 'ROOT', tmp_path)
    real = gen_docs.generate
    monkeypatch.setattr(gen_docs, 'generate', lambda root=tmp_path: real(root))
    assert gen_docs.main(['--check']) == 0
    (tmp_path / 'docs' / 'parameters.md').write_text('# edited by hand\n')
    assert gen_docs.main(['--check']) == 1
    assert 'docs/parameters.md' in capsys.readouterr().err
    assert (tmp_path / 'docs' / 'parameters.md').read_text() == '# edited by hand\n'


def test_parameters_md_lists_every_declared_parameter_once_per_node():
    """Every ParamSpec of every node, and every value a params file sets, is in
    docs/parameters.md; nothing else is.
    """
    text = (DOCS / 'parameters.md').read_text()
    sections = dict(re.findall(r'^## (.+?)\n(.*?)(?=^## |\Z)', text, re.M | re.S))
    specs = gen_docs.node_specs()
    assert set(sections) == {'Every node', *gen_docs.NODES}
    for key, title in [('common', 'Every node'), *((n, n) for n in gen_docs.NODES)]:
        names = re.findall(r'^\| `([a-z_]+)` \|', sections[title], re.M)
        assert names == [s.name for s in specs[key]], title
    for node in gen_docs.NODES:
        row = {m.group(1): m.group(0) for m in
               re.finditer(r'^\| `([a-z_]+)` \|.*$', sections[node], re.M)}
        for name, value in gen_docs.params_file_values(node).items():
            if name in row:                           # the node's own parameter
                assert f'`{gen_docs._value(value)}`' in row[name], (node, name)


def test_readme_tables_follow_the_contract():
    """The README's topic table names each topic with the contract's type and
    QoS profile; its service table each service with its type.
    """
    text = README.read_text()
    c = load_contract()
    rows = {cells[1].strip('` '): [x.strip() for x in cells[2:-1]] for cells in
            (line.split('|') for line in text.splitlines() if line.startswith('| `'))}
    for t in c.topics.values():
        name = t.name.replace('{term}', '<term>')
        assert name in rows, name
        assert rows[name][0] == t.type.replace('/msg/', '/') and rows[name][1] == t.qos, name
    assert c.services
    for s in c.services.values():
        assert rows[s.name][0] == s.type, s.name
    for profile in c.qos_profiles:
        assert f'`{profile}`' in text, profile


def _slug(heading: str) -> str:
    """The GitHub anchor of a heading."""
    s = re.sub(r'[^\w\- ]', '', heading.strip().lower())
    return s.replace(' ', '-')


@pytest.mark.parametrize('md', _markdown_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_links_resolve(md):
    """Every relative link points at a file or folder of the repository (and
    an anchor at a heading of its file); nothing points outside the repository.
    """
    text = md.read_text()
    bad = []
    for target in re.findall(r'\]\(([^)\s]+)\)', text):
        if re.match(r'[a-z]+://', target):
            continue
        path, _, anchor = target.partition('#')
        dest = (md.parent / path).resolve() if path else md
        rel = dest.relative_to(ROOT).as_posix() if dest.is_relative_to(ROOT) else None
        if rel is None:
            bad.append(f'{target}: outside the repository')
        elif rel in PENDING:
            continue
        elif not dest.exists():
            bad.append(f'{target}: no such file')
        elif anchor and dest.is_file():
            slugs = {_slug(h) for h in re.findall(r'^#+ (.+)$', dest.read_text(), re.M)}
            if anchor not in slugs:
                bad.append(f'{target}: no heading #{anchor}')
    assert not bad, bad


def test_readme_is_short_and_keeps_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    first_block = text.split('```bash\n', 1)[1].split('```', 1)[0]
    assert [line.split()[:2] for line in first_block.splitlines()] == [['make', 'demo'],
                                                                       ['make', 'test']]
    assert 'make test' in (ROOT / '.ci' / 'run').read_text()
    assert (DOCS / 'img' / 'demo_path.png').is_file() and 'docs/img/demo_path.png' in text


def test_nothing_cites_files_users_do_not_have():
    """The shipped text cites docs/equations.md, not the model file of the
    development machine, which a user's clone does not have.  Only the
    optional developer tools (``../shared/tools``: the real ros2 CLI, which
    tests use when present and skip without) may be named.
    """
    gone = re.compile(r'\.\./' + 'shared(?!/tools)|EQUATIONS' + r'\.md')
    found = []
    for sub in ('hexapod_control', 'config', 'msg_configs', 'docs', 'test', 'bench'):
        for p in (ROOT / sub).rglob('*'):
            if p.suffix in ('.py', '.md', '.yaml') and p.is_file():
                found += [f'{p.relative_to(ROOT)}: {m}' for m in gone.findall(p.read_text())]
    found += [f'README.md: {m}' for m in gone.findall(README.read_text())]
    assert not found, found


# A measurement (≈ 45 µs, ~25 %), a date: what `ros2 param describe` must not print.
_MEASUREMENT = re.compile(r'[~≈]\s*\d|\d\s*%|\b20\d\d-\d\d-\d\d\b')


def test_parameter_and_contract_descriptions_hold_no_measurements():
    texts = [(f'{node}.{s.name}', s.description) for node, specs in gen_docs.node_specs().items()
             for s in specs]
    c = load_contract()
    texts += [(f'topics.{k}', t.description + ' ' + t.units) for k, t in c.topics.items()]
    texts += [(f'services.{k}', s.description + ' ' + s.units) for k, s in c.services.items()]
    assert _MEASUREMENT.search('frozen: ~45 us per step') and _MEASUREMENT.search('25 % less')
    bad = [(k, m.group(0)) for k, d in texts for m in [_MEASUREMENT.search(d)] if m]
    assert not bad, bad


def _md_table(text: str, after: str) -> np.ndarray:
    """The numeric rows of the first table after the line starting ``after``."""
    lines = text[text.index(after):].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith('|'))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith('|'):
            break
        rows.append([float(x.replace('−', '-')) for x in line.strip('|').split('|')[1:]])
    return np.array(rows)


def test_equations_md_has_the_machine_files_geometry_and_the_papers_examples(model):
    """Tables I and II of docs/equations.md are config/hexapod.yaml's points, and
    its example pose, lengths (31) and Table III are what the code computes.
    """
    from hexapod_control import kinematics as kin
    text = (DOCS / 'equations.md').read_text()
    np.testing.assert_array_equal(_md_table(text, 'Platform points').T, model.platform_points)
    np.testing.assert_array_equal(_md_table(text, 'Base points').T, model.base_points)
    q = model.poses['paper_example']
    m = re.search(r'q = \(([^)]*)\) gives\nl = \(([^)]*)\)', text)
    pose, lengths = (np.array([float(x.replace('−', '-')) for x in g.split(',')])
                     for g in m.groups())
    np.testing.assert_array_equal(pose, q)
    np.testing.assert_allclose(lengths, kin.strut_lengths(model, q), atol=1e-4)   # printed digits
    table3 = _md_table(text, 'Table III')
    r = kin.forward_kinematics(model, kin.strut_lengths(model, q), model.poses['paper_fk_guess'])
    np.testing.assert_array_equal(table3[0], model.poses['paper_fk_guess'])
    np.testing.assert_allclose(table3[1:], np.asarray(r.history)[1:4], atol=2e-6)


def test_the_frames_drawing_is_drawn_from_the_machine_and_setup_files(tmp_path):
    """docs/frames.png (the README's Conventions) comes from gen_docs --figures:
    the function draws a PNG from the shipped files.
    """
    from hexapod_control.model import load_model
    from hexapod_control.toolpath import load_setup
    from hexapod_control.tools._plots import frames_figure
    out = frames_figure(tmp_path / 'frames.png', load_model(), load_setup(ROOT / 'config' / 'setup.yaml'))
    assert (tmp_path / 'frames.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and out.endswith('.png')
    assert (ROOT / 'docs' / 'frames.png').is_file()
