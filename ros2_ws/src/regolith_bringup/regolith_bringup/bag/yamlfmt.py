"""YAML text laid out like yaml-cpp's default block style (what rosbag2 writes), with PyYAML.

rosbag2 writes metadata.yaml and the `offered_qos_profiles` channel metadata with yaml-cpp; this
PyYAML dumper keeps its layout (insertion order, 2-space indents, sequences indented inside maps,
`~` for null, `""` for an empty string, double quotes where quoting is needed, no trailing newline)
so that files diff cleanly against ones from a native install.
"""

from __future__ import annotations

from typing import Any

import yaml


class _YamlCppDumper(yaml.SafeDumper):
    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)  # PyYAML puts a map's sequence at its key's column

    def choose_scalar_style(self):
        style = super().choose_scalar_style()
        return '"' if style == "'" else style  # yaml-cpp quotes with double quotes


def _null(dumper, _value):
    return dumper.represent_scalar('tag:yaml.org,2002:null', '~')


def _str(dumper, value):
    return dumper.represent_scalar('tag:yaml.org,2002:str', value, style='"' if value == '' else None)


_YamlCppDumper.add_representer(type(None), _null)
_YamlCppDumper.add_representer(str, _str)


def dump_document(value: Any) -> str:
    """YAML text of a dict / list / scalar, yaml-cpp style, without a trailing newline."""
    return yaml.dump(value, Dumper=_YamlCppDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=float('inf')).rstrip('\n')
