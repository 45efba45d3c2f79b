"""The message bus: an interface, a Zenoh implementation and an in-memory one."""

from services.bus.base import Bus, Handle, Latest, Publisher, Queued
from services.bus.memory import MemoryBus
from services.bus.settings import BusSettings, zenoh_config
from services.bus.zenoh_bus import ZenohBus


def open_bus(settings: BusSettings) -> ZenohBus:
    """A Zenoh bus for `settings`."""
    return ZenohBus(settings)


__all__ = [
    "Bus",
    "BusSettings",
    "Handle",
    "Latest",
    "MemoryBus",
    "Publisher",
    "Queued",
    "ZenohBus",
    "open_bus",
    "zenoh_config",
]
