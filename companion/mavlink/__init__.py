"""The MAVLink edge: typed message dataclasses (:mod:`.messages`, the only module that imports
pymavlink), byte transports with signing (:mod:`.transport`) and the link that frames, filters
and counts (:mod:`.link`). It knows nothing of the Pilot: it moves typed messages."""
