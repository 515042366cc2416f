"""USB/HID discovery for ``rehabvr doctor`` and the operator window: Kinect v2 sensors and Oculus headsets.

Kinect v2 sensors are found through pyusb (libusb), Rift headsets through
hidapi (hidraw on Linux).  Each check says plainly what is missing: the
libusb backend, the hidapi library, or the permission to open a device (the
udev rule in ``docs/devices.md``).  The probes can be injected, so the logic
is tested without hardware.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

MICROSOFT_VENDOR_ID = 0x045E
KINECT_V2_PRODUCTS = {0x02D8: "Kinect v2", 0x02C4: "Kinect v2 (preview / Kinect for Windows v2)"}
OCULUS_VENDOR_ID = 0x2833
OCULUS_PRODUCTS = {0x0021: "Rift DK2", 0x0001: "Rift DK1", 0x0201: "Rift DK2 positional camera"}
HEADSET_PRODUCTS = (0x0021, 0x0001)

UDEV_HINT = "install the udev rule from docs/devices.md (/etc/udev/rules.d/70-rehabvr.rules) and replug the device"
LIBUSB_HINT = "the libusb-1.0 backend of pyusb is missing: install libusb-1.0-0 (Debian/Ubuntu) or libusb (other systems)"
HIDAPI_HINT = "the hidapi library is missing or broken: `pip install hidapi` in the rehabvr environment"


@dataclass(frozen=True)
class FoundDevice:
    """One connected device: ``accessible`` False with ``problem`` saying why it cannot be opened."""

    kind: str                 # "kinect" or "headset"
    vendor_id: int
    product_id: int
    name: str
    location: str             # "bus 1 address 4" or the hidraw path
    serial: str = ""
    accessible: bool = True
    problem: str = ""

    @property
    def usb_id(self) -> str:
        return f"{self.vendor_id:04x}:{self.product_id:04x}"


@dataclass(frozen=True)
class DeviceReport:
    """What discovery found and what stops the rest from working."""

    kinects: tuple[FoundDevice, ...] = ()
    headsets: tuple[FoundDevice, ...] = ()
    problems: tuple[str, ...] = field(default_factory=tuple)

    @property
    def ok(self) -> bool:
        return not self.problems

    def lines(self) -> list[str]:
        """Human-readable lines, one per device or problem."""
        out = []
        for dev in self.kinects + self.headsets:
            state = "ok" if dev.accessible else f"NOT ACCESSIBLE: {dev.problem}"
            serial = f" serial {dev.serial}" if dev.serial else ""
            out.append(f"{dev.name} [{dev.usb_id}] at {dev.location}{serial}: {state}")
        if not self.kinects:
            out.append("no Kinect v2 on this computer's USB (normal on the main PC: sensors stream from their nodes over LSL)")
        if not self.headsets:
            out.append("no Oculus Rift headset found (the simulated headset will be used)")
        out.extend(f"problem: {p}" for p in self.problems)
        return out


def _pyusb_find() -> list[Any]:
    import usb.core

    return list(usb.core.find(find_all=True))


def _usb_serial(dev: Any) -> str:
    import usb.util

    if not getattr(dev, "iSerialNumber", 0):
        return ""
    return usb.util.get_string(dev, dev.iSerialNumber) or ""


def _is_permission_error(exc: BaseException) -> bool:
    return getattr(exc, "errno", None) in (13, 1) or "access" in str(exc).lower() or "permission" in str(exc).lower()


def find_kinects(usb_find: Callable[[], Iterable[Any]] = _pyusb_find, serial_of: Callable[[Any], str] = _usb_serial) -> tuple[list[FoundDevice], list[str], list[Any]]:
    """Kinect v2 sensors on USB; returns (devices, problems, every USB device seen)."""
    try:
        devices = list(usb_find())
    except ImportError:
        return [], ["pyusb is not installed: `pip install pyusb` in the rehabvr environment"], []
    except Exception as exc:   # usb.core.NoBackendError and friends
        if type(exc).__name__ == "NoBackendError" or "backend" in str(exc).lower():
            return [], [LIBUSB_HINT], []
        return [], [f"USB enumeration failed ({exc})"], []
    found, problems = [], []
    for dev in devices:
        if dev.idVendor != MICROSOFT_VENDOR_ID or dev.idProduct not in KINECT_V2_PRODUCTS:
            continue
        location = f"bus {getattr(dev, 'bus', '?')} address {getattr(dev, 'address', '?')}"
        try:
            serial, ok, problem = serial_of(dev), True, ""
        except Exception as exc:   # usb.core.USBError, ValueError from a device we may not open
            serial, ok = "", False
            problem = f"permission denied — {UDEV_HINT}" if _is_permission_error(exc) else f"cannot be opened ({exc})"
        found.append(FoundDevice("kinect", dev.idVendor, dev.idProduct, KINECT_V2_PRODUCTS[dev.idProduct], location, serial, ok, problem))
        if not ok:
            problems.append(f"Kinect v2 at {location}: {problem}")
    return found, problems, devices


def _hid_enumerate() -> list[dict]:
    import hid

    return list(hid.enumerate(OCULUS_VENDOR_ID, 0))


def _hid_try_open(path: bytes) -> None:
    import hid

    dev = hid.device()
    dev.open_path(path)
    dev.close()


def find_headsets(hid_enumerate: Callable[[], Iterable[dict]] = _hid_enumerate, hid_open: Callable[[bytes], None] = _hid_try_open,
                  usb_devices: Iterable[Any] = ()) -> tuple[list[FoundDevice], list[str]]:
    """Rift headsets through hidapi; a Rift that pyusb sees but hidapi does not points at hidraw permissions."""
    try:
        infos = [i for i in hid_enumerate() if i.get("vendor_id") == OCULUS_VENDOR_ID and i.get("product_id") in HEADSET_PRODUCTS]
    except ImportError:
        return [], [HIDAPI_HINT]
    except Exception as exc:
        return [], [f"HID enumeration failed ({exc}); {HIDAPI_HINT}"]
    found, problems, seen = [], [], set()
    for info in infos:
        if info.get("interface_number", 0) not in (0, -1):
            continue
        pid = info["product_id"]
        path = info.get("path", b"")
        location = path.decode(errors="replace") if isinstance(path, bytes) else str(path)
        try:
            hid_open(path)
            ok, problem = True, ""
        except OSError as exc:
            ok = False
            problem = f"cannot open the HID device — {UDEV_HINT}" if _is_permission_error(exc) or "open failed" in str(exc) else str(exc)
        seen.add(pid)
        found.append(FoundDevice("headset", OCULUS_VENDOR_ID, pid, OCULUS_PRODUCTS[pid], location, info.get("serial_number") or "", ok, problem))
        if not ok:
            problems.append(f"{OCULUS_PRODUCTS[pid]} at {location}: {problem}")
    for dev in usb_devices:
        if dev.idVendor == OCULUS_VENDOR_ID and dev.idProduct in HEADSET_PRODUCTS and dev.idProduct not in seen:
            name = OCULUS_PRODUCTS[dev.idProduct]
            problems.append(f"{name} is on USB but hidapi cannot see it: the hidraw node is missing or not readable — {UDEV_HINT}")
            found.append(FoundDevice("headset", OCULUS_VENDOR_ID, dev.idProduct, name, f"bus {getattr(dev, 'bus', '?')} address "
                                     f"{getattr(dev, 'address', '?')}", "", False, "no accessible HID interface"))
    return found, problems


def discover(usb_find: Callable[[], Iterable[Any]] = _pyusb_find, serial_of: Callable[[Any], str] = _usb_serial,
             hid_enumerate: Callable[[], Iterable[dict]] = _hid_enumerate, hid_open: Callable[[bytes], None] = _hid_try_open) -> DeviceReport:
    """Every Kinect v2 and Rift on this computer and every reason one of them cannot be used."""
    kinects, usb_problems, usb_devices = find_kinects(usb_find, serial_of)
    headsets, hid_problems = find_headsets(hid_enumerate, hid_open, usb_devices)
    return DeviceReport(tuple(kinects), tuple(headsets), tuple(usb_problems + hid_problems))
