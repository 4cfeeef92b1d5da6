"""The parameter hash (core.params.values_fingerprint)."""

import hashlib
import json

from semplan_ops.core.params import RouteParams, values_fingerprint


def test_values_fingerprint_follows_values_not_order():
    a = RouteParams().to_dict()
    assert values_fingerprint(a) == values_fingerprint(dict(reversed(list(a.items()))))
    assert values_fingerprint(a) != values_fingerprint(RouteParams(battery_wh=50.0).to_dict())
    # the same digest the data versions have always used (sha256 of sorted-key JSON, 16 hex chars)
    assert values_fingerprint({"x": 1}) == hashlib.sha256(json.dumps({"x": 1}, sort_keys=True).encode()).hexdigest()[:16]
