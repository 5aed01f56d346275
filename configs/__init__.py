"""Configuration files shipped with mmpa-bt (package data, no code).

``robots/*.yaml`` robot configs, ``sim/*.yaml`` simulated worlds, ``zenoh/*.json5`` zenoh
session profiles. Code finds them with ``importlib.resources.files("configs")``.
"""
