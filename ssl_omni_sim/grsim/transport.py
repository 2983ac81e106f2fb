"""
The bridge's UDP sockets: commands out, vision in. Non-blocking; errors are returned as text.

Nothing here raises for what the network does: an address that does not resolve, a send the
kernel refuses (no route, a broadcast address), a vision port another program holds. Each
call returns what went wrong so the node can warn and go on; :class:`VisionSocket` binds again
on each :meth:`~VisionSocket.receive` until it succeeds.

Vision, multicast or unicast (``grsim.vision_address``): the league sends vision to the
multicast group 224.5.23.2, and every program on the host that joins it gets a copy (the
socket is bound with ``SO_REUSEADDR``, as ssl-vision's clients do). A unicast address (a
machine without multicast, grSim's vision address set to 127.0.0.1) feeds one receiver only:
the bridge binds without ``SO_REUSEADDR``, so a second program on that port is reported ("port
in use") instead of silently taking half of the datagrams. To run another vision client beside
the bridge, use the multicast group, or forward the datagrams to a second port.
"""

import errno
import ipaddress
import socket
from typing import List, Optional, Tuple

#: The largest datagram read (an SSL-Vision packet with geometry is a few kB).
MAX_DATAGRAM = 65535
#: At most this many datagrams are read per call (one frame of grSim's is four).
MAX_PER_RECEIVE = 256


class CommandSocket:
    """One UDP socket sending to ``address`` (resolved on first use, again after a failure)."""

    def __init__(self, address: str):
        """Open the socket (bound to any free port; the simulator answers there)."""
        self.address = address
        self._resolved: Optional[str] = None
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.setblocking(False)
        #: Datagrams the simulator sent back (RobotControlResponse), read and discarded.
        self.answers = 0

    def send(self, data: bytes, port: int) -> Optional[str]:
        """Send one datagram to ``port``; return None, or why it was not sent."""
        if self._resolved is None:
            try:
                self._resolved = socket.gethostbyname(self.address)
            except OSError as error:
                return f'cannot resolve grsim.address {self.address!r}: {error}'
        try:
            self._socket.sendto(data, (self._resolved, port))
        except OSError as error:
            if self._resolved != self.address:
                self._resolved = None       # a host name: resolve it again next time
            return (f'cannot send to {self.address}:{port}: '
                    f'{error.strerror or error.__class__.__name__}')
        return None

    def drain(self) -> None:
        """Read and discard what the simulator answered (it answers each RobotControl)."""
        for _ in range(MAX_PER_RECEIVE):
            try:
                self._socket.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                # An ICMP "port unreachable" of an earlier send surfaces here: no simulator.
                return
            self.answers += 1

    def close(self) -> None:
        """Close the socket."""
        self._socket.close()


class VisionSocket:
    """The vision port: multicast joined or unicast bound, non-blocking (see the module)."""

    def __init__(self, address: str, port: int):
        """Remember where to listen; :meth:`open` (or the first receive) binds."""
        self.address = address
        self.requested_port = port
        self.multicast = ipaddress.IPv4Address(address).is_multicast
        self._socket: Optional[socket.socket] = None

    @property
    def port(self) -> Optional[int]:
        """Return the bound port, the free one chosen for 0, or None while unbound."""
        return None if self._socket is None else self._socket.getsockname()[1]

    def open(self) -> Optional[str]:
        """Bind (and join the group); return None, or why it failed (the socket stays shut)."""
        if self._socket is not None:
            return None
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.multicast:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(('', self.requested_port))
                membership = socket.inet_aton(self.address) + socket.inet_aton('0.0.0.0')
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            else:
                sock.bind((self.address, self.requested_port))
            sock.setblocking(False)
        except OSError as error:
            sock.close()
            reason = error.strerror or error.__class__.__name__
            if error.errno == errno.EADDRINUSE:
                reason = 'port in use (one unicast vision port feeds one receiver)'
            return f'cannot listen for vision on {self.address}:{self.requested_port}: {reason}'
        self._socket = sock
        return None

    def receive(self) -> Tuple[List[bytes], Optional[str]]:
        """Return the datagrams waiting (at most :data:`MAX_PER_RECEIVE`) and any error."""
        error = self.open()
        if error is not None:
            return [], error
        datagrams = []
        for _ in range(MAX_PER_RECEIVE):
            try:
                datagrams.append(self._socket.recv(MAX_DATAGRAM))
            except (BlockingIOError, InterruptedError):
                break
            except OSError as failure:
                return datagrams, f'vision socket: {failure.strerror or failure}'
        return datagrams, None

    def close(self) -> None:
        """Close the socket (it binds again on the next receive)."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None
