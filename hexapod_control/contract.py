"""The topic contract (msg_configs/topics.yaml) as Python objects.

Every node and tool takes topic and service names, message and service
types, QoS and joint names from here; no topic or service name is spelled
anywhere else in code::

    from hexapod_control.contract import load_contract
    c = load_contract()
    node.create_subscription(c.msg_type('pose_target'), c.name('pose_target'),
                             cb, c.qos('pose_target'))

Names are relative (``setpoint/cartesian``) so ``-r __ns:=/cell1`` and topic
remaps work; ``/diagnostics`` and ``/clock`` are absolute by ROS convention.
A templated name (``feedforward/terms/{term}``) is formatted with
``c.name('feedforward_terms', term='gravity')``.  Services (``services:``)
are named the same way: ``c.service_name('reset_fault')``,
``c.srv_type('reset_fault')``.

The message classes and rclpy QoS objects are imported lazily, so reading the
contract needs only PyYAML.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import functools
import importlib
import re
from typing import Mapping

__all__ = ['ContractError', 'TopicSpec', 'ServiceSpec', 'Contract', 'default_contract_file', 'load_contract']

PACKAGE = 'hexapod_control'
_NAME_RE = re.compile(r'^(/?)[a-z][a-z0-9_]*(/[a-z{][a-z0-9_{}]*)*$')
_ABSOLUTE_OK = {'/diagnostics', '/clock'}
_QOS_KEYS = {'reliability', 'durability', 'history', 'depth', 'reader_depth', 'reader_reliability'}


class ContractError(ValueError):
    """The contract file is malformed, or a key asked for does not exist."""


@dataclass(frozen=True)
class TopicSpec:
    """One entry of ``topics:``.

    key: the entry's key (what code refers to); name: the topic name
    (relative, snake_case; may hold a ``{term}`` field); type:
    ``pkg/msg/Type``; qos: name of a profile of ``qos_profiles``; frame: frame
    key of ``frames`` (or None); joints: key of ``joint_names`` (or None);
    units, description: documentation; extra: any other fields (e.g. terms).
    """

    key: str
    name: str
    type: str  # noqa: A003 (the contract file's field name, read by the nodes and tools)
    qos: str
    frame: str | None = None
    joints: str | None = None
    units: str = ''
    description: str = ''
    extra: Mapping = field(default_factory=dict)


@dataclass(frozen=True)
class ServiceSpec:
    """One entry of ``services:``.

    key: the entry's key (what code refers to); name: the service name
    (relative, snake_case, like the topics: namespaces and remaps apply);
    type: ``pkg/srv/Type``; description, units: documentation; extra: any
    other fields (servers, clients).
    """

    key: str
    name: str
    type: str  # noqa: A003 (the contract file's field name, read by the nodes and tools)
    units: str = ''
    description: str = ''
    extra: Mapping = field(default_factory=dict)


@dataclass(frozen=True)
class Contract:
    """The parsed contract: topics and services by key, QoS profiles, frames
    and joint names.
    """

    topics: Mapping[str, TopicSpec]
    qos_profiles: Mapping[str, Mapping]
    frames: Mapping[str, str]
    joint_names: Mapping[str, tuple]
    source: str = '<dict>'
    services: Mapping[str, ServiceSpec] = field(default_factory=dict)

    def topic(self, key: str) -> TopicSpec:
        try:
            return self.topics[key]
        except KeyError:
            raise ContractError(f'no topic {key!r} in the contract ({self.source})') from None

    def name(self, key: str, **fields) -> str:
        """Topic name of ``key``; templated names are formatted with ``fields``."""
        spec = self.topic(key)
        if fields or '{' in spec.name:
            try:
                return spec.name.format(**fields)
            except KeyError as e:
                raise ContractError(f'topic {key!r} name {spec.name!r} needs field {e}') from None
        return spec.name

    def msg_type(self, key: str):
        """The message class of ``key`` (imported on first use)."""
        return _import_type(self.topic(key).type)

    def service(self, key: str) -> ServiceSpec:
        try:
            return self.services[key]
        except KeyError:
            raise ContractError(f'no service {key!r} in the contract ({self.source})') from None

    def service_name(self, key: str) -> str:
        """Service name of ``key`` (relative: resolved in the node's namespace)."""
        return self.service(key).name

    def srv_type(self, key: str):
        """The service class of ``key`` (imported on first use)."""
        return _import_type(self.service(key).type)

    def qos(self, key: str, reader: bool = False):
        """The rclpy QoSProfile of ``key``: the writer's (``depth``: the history a
        reliable writer keeps for slow readers) or, with ``reader=True``, a
        node's real-time subscription (``reader_depth`` when the profile has
        one: the backlog a node that fell behind works through;
        ``reader_reliability``: best_effort spares the writer the
        acknowledgements of a reader that only wants the newest sample).
        """
        p = dict(self.qos_profiles[self.topic(key).qos])
        if reader:
            p['depth'] = p.get('reader_depth', p.get('depth', 10))
            p['reliability'] = p.get('reader_reliability', p.get('reliability', 'reliable'))
        return _qos_profile(p)

    def joints(self, key: str) -> tuple:
        """Joint names of ``key`` (e.g. the six strut names of strut_feedback)."""
        j = self.topic(key).joints
        if j is None:
            raise ContractError(f'topic {key!r} has no joints')
        return self.joint_names[j]

    def frame(self, key: str) -> str:
        """frame_id the messages of ``key`` carry."""
        f = self.topic(key).frame
        if f is None:
            raise ContractError(f'topic {key!r} has no frame')
        return self.frames[f]

    def terms(self) -> tuple:
        """Names of the feedforward terms, as the contract's feedforward_terms.terms lists them."""
        return tuple(self.topic('feedforward_terms').extra.get('terms', ()))

    @property
    def strut_names(self) -> tuple:
        return self.joint_names['struts']

    @property
    def pose_names(self) -> tuple:
        return self.joint_names['pose']

    @classmethod
    def from_dict(cls, d: Mapping, source: str = '<dict>') -> 'Contract':
        if not isinstance(d, Mapping):
            raise ContractError(f'{source}: the contract must be a mapping')
        frames = dict(d.get('frames') or {})
        joints = {k: tuple(str(n) for n in v) for k, v in (d.get('joint_names') or {}).items()}
        profiles = {}
        for k, v in (d.get('qos_profiles') or {}).items():
            if not isinstance(v, Mapping) or set(v) - _QOS_KEYS:
                raise ContractError(f'{source}: qos_profiles.{k}: keys must be among {sorted(_QOS_KEYS)}')
            profiles[k] = dict(v)
        topics = {}
        seen = {}
        for key, t in (d.get('topics') or {}).items():
            where = f'{source}: topics.{key}'
            name = _entry(where, key, t, ('name', 'type', 'qos'), seen, lambda n: (
                _NAME_RE.match(n) and not (n.startswith('/') and n not in _ABSOLUTE_OK)),
                f'must be relative snake_case (absolute only for {sorted(_ABSOLUTE_OK)})')
            if t['qos'] not in profiles:
                raise ContractError(f'{where}: unknown qos profile {t["qos"]!r}')
            if t.get('frame') is not None and t['frame'] not in frames:
                raise ContractError(f'{where}: unknown frame {t["frame"]!r}')
            if t.get('joints') is not None and t['joints'] not in joints:
                raise ContractError(f'{where}: unknown joint list {t["joints"]!r}')
            if str(t['type']).count('/') != 2:
                raise ContractError(f'{where}: type must be pkg/msg/Type (got {t["type"]!r})')
            known = {'name', 'type', 'qos', 'frame', 'joints', 'units', 'description'}
            topics[key] = TopicSpec(
                key=key, name=name, type=str(t['type']), qos=str(t['qos']),
                frame=t.get('frame'), joints=t.get('joints'), units=str(t.get('units', '')),
                description=str(t.get('description', '')),
                extra={k: v for k, v in t.items() if k not in known})
        services = {}
        for key, t in (d.get('services') or {}).items():
            where = f'{source}: services.{key}'
            name = _entry(where, key, t, ('name', 'type'), seen, lambda n: (
                _NAME_RE.match(n) and not n.startswith('/') and '{' not in n),
                'must be relative snake_case')
            parts = str(t['type']).split('/')
            if len(parts) != 3 or parts[1] != 'srv':
                raise ContractError(f'{where}: type must be pkg/srv/Type (got {t["type"]!r})')
            known = {'name', 'type', 'units', 'description'}
            services[key] = ServiceSpec(
                key=key, name=name, type=str(t['type']), units=str(t.get('units', '')),
                description=str(t.get('description', '')),
                extra={k: v for k, v in t.items() if k not in known})
        return cls(topics=topics, qos_profiles=profiles, frames=frames, joint_names=joints,
                   source=source, services=services)


def _entry(where: str, key: str, t, required, seen: dict, name_ok, name_rule: str) -> str:
    """The checks every topic and service entry shares: a mapping with the
    ``required`` keys, a name that passes ``name_ok`` (else ``name_rule`` says
    why) and is not taken by another entry (``seen``: name -> key, updated).
    Returns the name.
    """
    if not isinstance(t, Mapping):
        raise ContractError(f'{where}: must be a mapping')
    for req in required:
        if req not in t:
            raise ContractError(f'{where}: missing {req!r}')
    name = str(t['name'])
    if not name_ok(name):
        raise ContractError(f'{where}: name {name!r} {name_rule}')
    if name in seen:
        raise ContractError(f'{where}: name {name!r} already used by {seen[name]!r}')
    seen[name] = key
    return name


def default_contract_file() -> str:
    """Installed ``share/hexapod_control/msg_configs/topics.yaml``, else the source tree's."""
    from .model import share_file
    return share_file('msg_configs', 'topics.yaml')


@functools.lru_cache(maxsize=8)
def load_contract(path: str | None = None) -> Contract:
    """Parse the contract file (default: :func:`default_contract_file`); cached."""
    import yaml
    path = path or default_contract_file()
    try:
        with open(path, encoding='utf-8') as f:
            d = yaml.safe_load(f)
    except OSError as e:
        raise ContractError(f'cannot read the topic contract {path}: {e.strerror}') from None
    return Contract.from_dict(d, source=path)


@functools.lru_cache(maxsize=None)
def _import_type(type_name: str):
    pkg, kind, name = type_name.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError) as e:
        what = 'service' if kind == 'srv' else 'message'
        raise ContractError(f'cannot import {what} type {type_name}: {e}') from None


def _qos_profile(p: Mapping):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(
        reliability=ReliabilityPolicy[str(p.get('reliability', 'reliable')).upper()],
        durability=DurabilityPolicy[str(p.get('durability', 'volatile')).upper()],
        history=HistoryPolicy[str(p.get('history', 'keep_last')).upper()],
        depth=int(p.get('depth', 10)))
