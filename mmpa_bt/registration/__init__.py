"""Coloured registration of a capture against the taught cloud (``T_target_source``)."""
