"""Interface types: type-string parsing, class import, definition files, listings.

Mirrors rosidl_runtime_py (get_message, get_interface_path, get_*_interfaces), which is not on
PyPI. Interface names come from the ament index resource type ``rosidl_interfaces``.
"""

from __future__ import annotations

import importlib
import os
from typing import Dict, Iterable, List, Optional, Tuple

INTERFACE_KINDS = ('msg', 'srv', 'action')


def parse_type(identifier: str, default_kind: Optional[str] = None) -> Tuple[str, Optional[str], str]:
    """Split 'pkg/msg/T' or 'pkg/T' into (pkg, kind, name); kind is default_kind for 'pkg/T'."""
    parts = identifier.split('/')
    if len(parts) == 3 and all(parts):
        return parts[0], parts[1], parts[2]
    if len(parts) == 2 and all(parts):
        return parts[0], default_kind, parts[1]
    raise ValueError(f"Invalid type '{identifier}'. Expected 'pkg/msg/Type' or 'pkg/Type'")


def _import_interface(identifier: str, kind: str):
    pkg, parsed_kind, name = parse_type(identifier, default_kind=kind)
    if parsed_kind != kind:
        raise ValueError(f"Expected a '{kind}' interface, got '{identifier}'")
    module = importlib.import_module(f'{pkg}.{kind}')
    return getattr(module, name)


def get_message(identifier: str):
    """Message class for 'pkg/msg/T' or 'pkg/T' (like rosidl_runtime_py.utilities.get_message).

    Raises ValueError, ModuleNotFoundError or AttributeError when the type is unknown.
    """
    return _import_interface(identifier, 'msg')


def get_service(identifier: str):
    return _import_interface(identifier, 'srv')


def get_message_or_error(identifier: str):
    """get_message, with the error ros2topic reports for an unknown type."""
    try:
        return get_message(identifier)
    except (AttributeError, ModuleNotFoundError, ValueError):
        raise RuntimeError('The passed message type is invalid') from None


def message_type_name(msg_or_class) -> str:
    """'pkg/msg/T' for a message class or instance."""
    cls = msg_or_class if isinstance(msg_or_class, type) else type(msg_or_class)
    pkg = cls.__module__.split('.')[0]
    return f'{pkg}/msg/{cls.__name__}'


def import_namespaced_type(namespaced_type):
    """Class of a rosidl_parser.definition.NamespacedType (e.g. from a message's SLOT_TYPES)."""
    module = importlib.import_module('.'.join(namespaced_type.namespaces))
    return getattr(module, namespaced_type.name)


# --- definition files and listings (ament index resource 'rosidl_interfaces') ---------------

def _has_package(package_name: str) -> Optional[str]:
    from ament_index_python import has_resource
    return has_resource('packages', package_name)


def get_interface_packages() -> List[str]:
    from ament_index_python import get_resources
    return list(get_resources('rosidl_interfaces').keys())


def _get_raw_interfaces(package_names: Iterable[str] = ()) -> Dict[str, List[str]]:
    from ament_index_python import get_resource, get_resources
    package_names = list(package_names) or list(get_resources('rosidl_interfaces').keys())
    interfaces = {}
    for package_name in package_names:
        if not _has_package(package_name):
            raise LookupError(f"Unknown package '{package_name}'")
        try:
            content, _ = get_resource('rosidl_interfaces', package_name)
        except LookupError:
            continue
        interfaces[package_name] = content.splitlines()
    return interfaces


def get_interfaces(package_names: Iterable[str] = ()) -> Dict[str, List[str]]:
    """{pkg: ['msg/T', 'srv/S', ...]} without the generated helper names (those with '_')."""
    result = {}
    for pkg, names in _get_raw_interfaces(package_names).items():
        found = sorted({n.rsplit('.', 1)[0] for n in names if '_' not in n})
        if found:
            result[pkg] = found
    return result


def _get_kind(kind: str, package_names: Iterable[str] = ()) -> Dict[str, List[str]]:
    suffixes = ('.idl', '.' + kind)
    result = {}
    for pkg, names in _get_raw_interfaces(package_names).items():
        found = sorted({n.rsplit('.', 1)[0] for n in names
                        if '_' not in n and n.startswith(kind + '/') and n.endswith(suffixes)})
        if found:
            result[pkg] = found
    return result


def get_message_interfaces(package_names: Iterable[str] = ()) -> Dict[str, List[str]]:
    return _get_kind('msg', package_names)


def get_service_interfaces(package_names: Iterable[str] = ()) -> Dict[str, List[str]]:
    return _get_kind('srv', package_names)


def get_action_interfaces(package_names: Iterable[str] = ()) -> Dict[str, List[str]]:
    return _get_kind('action', package_names)


def get_interface_path(identifier: str) -> str:
    """Definition file of 'pkg/msg/T' (.msg, else .idl); 'pkg/T' tries msg, srv, action.

    Raises ValueError for a malformed name and LookupError for an unknown package or type.
    """
    parts = identifier.split('/')
    if len(parts) < 2:
        raise ValueError(
            f"Invalid name '{identifier}'. Expected at least two parts separated by '/'")
    if not all(parts):
        raise ValueError(f"Invalid name '{identifier}'. Must not contain empty parts")
    if '..' in parts:
        raise ValueError(f"Invalid name '{identifier}'. Must not contain '..'")
    prefix_path = _has_package(parts[0])
    if not prefix_path:
        raise LookupError(f"Unknown package '{parts[0]}'")
    if len(parts) == 2 and '.' not in parts[1]:
        for kind in INTERFACE_KINDS:
            for suffix in (kind, 'idl'):
                path = os.path.join(prefix_path, 'share', parts[0], kind, f'{parts[1]}.{suffix}')
                if os.path.exists(path):
                    return path
        raise LookupError(f"Could not find the interface '{identifier}'")
    interface_path = os.path.join(prefix_path, 'share', identifier)
    if '.' not in parts[-1]:
        with_suffix = f'{interface_path}.{parts[-2]}'
        if os.path.exists(with_suffix):
            return with_suffix
        interface_path += '.idl'
    if not os.path.exists(interface_path):
        raise LookupError(f"Could not find the interface '{interface_path}'")
    return interface_path


def normalize_identifier(identifier: str) -> str:
    """'pkg/T' -> 'pkg/<kind>/T' (the kind whose definition exists); others unchanged."""
    parts = identifier.split('/')
    if len(parts) == 2 and all(parts):
        path = get_interface_path(identifier)
        kind = os.path.basename(os.path.dirname(path))
        return f'{parts[0]}/{kind}/{parts[1]}'
    return identifier
