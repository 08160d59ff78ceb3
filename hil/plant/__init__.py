"""The physical world behind the devices: joints, independent kinematics, docking contact.

``dh_chain`` (independent FK), ``arm`` (joint angles → pose, wrench → joint loads),
``cable`` (tension-only cable and reel), ``docking`` (adapter, capture, seat, latch,
lift-off, wrench at the sensor), ``world`` (one SYNC of all of it), ``reference`` (the
paper's two runs as data under ``data/``). Model and numbers: docs/plant.md.
"""
