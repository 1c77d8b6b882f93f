"""Cache keys of stage results.

A key is the SHA-256 (first 24 hex digits) of the canonical JSON of: the stage
name and its artifact schema version, the config subtrees the stage reads, the
keys of its input artifacts, and the content hashes of the assets it reads
(mesh geometry, hand MJCF and metadata). Equal inputs give equal keys on any
machine; a change to anything a stage reads changes its key and the keys of
every stage downstream.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from typing import Any

KEY_LENGTH = 24


def canonical_json(value: Any) -> str:
    """JSON with sorted keys and no whitespace; the same value always gives the same text."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def cache_key(
    stage: str,
    schema_version: int,
    config: Mapping[str, Any],
    input_keys: Mapping[str, str],
    asset_hashes: Mapping[str, str],
) -> str:
    """The cache key of one stage result (see the module docstring)."""
    payload = {
        "stage": stage,
        "schema": schema_version,
        "config": dict(config),
        "inputs": dict(input_keys),
        "assets": dict(asset_hashes),
    }
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:KEY_LENGTH]
