"""A YAML loader that refuses a key given twice in one mapping (used by ``companion.validate.load_yaml``).

PyYAML's ``safe_load`` keeps the last of two equal keys without a word: a second ``failsafe:``
section in a daemon file would replace the first, a second ``rate_hz:`` override the first.
"""

from __future__ import annotations

import yaml


class DuplicateKey(Exception):
    """``key`` given again at ``where`` (``"line 7"``), first at ``first``."""

    def __init__(self, key: str, where: str, first: str) -> None:
        super().__init__(f"duplicate key {key!r} at {where} (first at {first})")
        self.key, self.where, self.first = key, where, first


class UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` raising :class:`DuplicateKey` for a repeated key in a mapping."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _value in node.value:
            key = self.construct_object(key_node, deep=True)
            line = f"line {key_node.start_mark.line + 1}"
            try:
                if key in seen:
                    raise DuplicateKey(str(key), line, seen[key])
                seen[key] = line
            except TypeError:  # an unhashable key: SafeLoader's own error follows
                break
        return super().construct_mapping(node, deep)
