"""The service runtime: zenoh sessions from a profile, typed messages, one worker thread per service,
health, liveliness and a clean stop."""

from services.runtime.bus import Bus, BusError, TypedPublisher
from services.runtime.config import BusConfig
from services.runtime.context import ServiceContext
from services.runtime.settings import ServiceSettings

__all__ = ["Bus", "BusConfig", "BusError", "ServiceContext", "ServiceSettings", "TypedPublisher"]
