"""MAVLink routing for the vehicle's one UDP socket (MAVLink routing rules, as an autopilot does).

A *link* is a peer UDP address. The configured outputs (GCS, companion,
``--out``) are links from the start; any address that sends a valid MAVLink
packet becomes a link too, and the (sysid, compid) pairs seen on it are
remembered so targeted messages find their way.

Decisions for a message that arrived on link ``src``:
- no target fields, or target_system 0 (broadcast): handled here and
  forwarded to every other link;
- target (1, 1) — this vehicle: handled here only;
- target (1, 0) — every component of this system: handled here and forwarded
  to the links where another component of system 1 was seen;
- any other target: not handled here; forwarded only to the links where that
  system (and component, unless 0) was seen; dropped if it was never seen.
A message is never sent back to the link it came from. Packets claiming to
come from the vehicle itself (1, 1) are dropped: an echo or an impostor.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Router", "Route", "MAX_LINKS"]

MAX_LINKS = 64  # learned peers; beyond this new addresses are not remembered (a flood cannot grow memory)

Address = tuple[str, int]


@dataclass(frozen=True)
class Route:
    local: bool  # handle it in the vehicle
    forward: tuple[Address, ...]  # links to pass the raw packet to


class Router:
    def __init__(self, sysid: int, compid: int, outputs: list[Address]):
        self.sysid = sysid
        self.compid = compid
        self._outputs: list[Address] = []
        for a in outputs:
            if a not in self._outputs:
                self._outputs.append(a)
        self._learned: list[Address] = []
        self._seen: dict[tuple[int, int], Address] = {}  # (sysid, compid) -> last address

    # ------------------------------------------------------------------ links
    def links(self) -> list[Address]:
        """Every link: configured outputs first, then learned peers (no duplicates)."""
        return self._outputs + self._learned

    def seen(self) -> dict[tuple[int, int], Address]:
        return dict(self._seen)

    def address_of(self, sysid: int, compid: int) -> Address | None:
        return self._seen.get((sysid, compid))

    def learn(self, sysid: int, compid: int, addr: Address) -> bool:
        """Remember that (sysid, compid) talks from ``addr``. False if refused (our own id, table full)."""
        if (sysid, compid) == (self.sysid, self.compid):
            return False
        if addr not in self._outputs and addr not in self._learned:
            if len(self._learned) >= MAX_LINKS:
                return False
            self._learned.append(addr)
        if (sysid, compid) in self._seen or len(self._seen) < 4 * MAX_LINKS:
            self._seen[(sysid, compid)] = addr
        return True

    # ---------------------------------------------------------------- routing
    def route(self, src: Address, target_system: int | None, target_component: int | None) -> Route:
        """Where a message from ``src`` goes (see the module docstring)."""
        others = tuple(a for a in self.links() if a != src)
        if target_system is None or target_system == 0:
            return Route(True, others)
        tc = target_component or 0
        if target_system == self.sysid and tc == self.compid:
            return Route(True, ())
        dest = []
        for (s, c), addr in self._seen.items():
            if s == target_system and (tc == 0 or c == tc) and addr != src and addr not in dest:
                dest.append(addr)
        local = target_system == self.sysid and tc == 0
        return Route(local, tuple(dest))
