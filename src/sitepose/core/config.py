"""Moved to :mod:`sitepose.io.config` (file loading lives in ``io``); kept so old imports still work."""

from sitepose.io.config import parse_yaml_mapping, validate_config, validation_message

__all__ = ["parse_yaml_mapping", "validate_config", "validation_message"]
