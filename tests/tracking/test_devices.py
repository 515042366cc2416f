"""USB/HID discovery with injected probes: devices found, libusb missing, permissions missing."""

from types import SimpleNamespace

from tracking.devices import LIBUSB_HINT, discover


def usb(vid, pid, bus=1, address=4):
    return SimpleNamespace(idVendor=vid, idProduct=pid, bus=bus, address=address, iSerialNumber=3)


def no_hid():
    return []


def test_kinects_and_headset_found():
    devices = [usb(0x045E, 0x02D8), usb(0x045E, 0x02C4, address=5), usb(0x045E, 0x0001), usb(0x2833, 0x0021)]
    report = discover(lambda: devices, lambda d: f"SN{d.address}",
                      lambda: [{"vendor_id": 0x2833, "product_id": 0x0021, "path": b"/dev/hidraw3", "interface_number": 0,
                                "serial_number": "DK2X"}], lambda path: None)
    assert report.ok
    assert [k.usb_id for k in report.kinects] == ["045e:02d8", "045e:02c4"]
    assert report.kinects[0].serial == "SN4"
    assert report.headsets[0].name == "Rift DK2" and report.headsets[0].location == "/dev/hidraw3"
    assert any("Rift DK2 [2833:0021]" in line and line.endswith("ok") for line in report.lines())


def test_missing_libusb_backend_is_said_plainly():
    class NoBackendError(Exception):
        pass

    def find():
        raise NoBackendError("No backend available")

    report = discover(find, lambda d: "", no_hid, lambda p: None)
    assert not report.ok and report.problems[0] == LIBUSB_HINT
    assert "libusb" in report.lines()[-1]


def test_permission_problems_point_at_the_udev_rule():
    class USBError(Exception):
        errno = 13

    def serial(dev):
        raise USBError("[Errno 13] Access denied (insufficient permissions)")

    def hid_open(path):
        raise OSError("open failed")

    report = discover(lambda: [usb(0x045E, 0x02D8)], serial,
                      lambda: [{"vendor_id": 0x2833, "product_id": 0x0021, "path": b"/dev/hidraw0", "interface_number": 0}], hid_open)
    assert not report.kinects[0].accessible and not report.headsets[0].accessible
    assert len(report.problems) == 2 and all("udev" in p for p in report.problems)


def test_rift_seen_by_usb_but_not_hidapi():
    report = discover(lambda: [usb(0x2833, 0x0021)], lambda d: "", no_hid, lambda p: None)
    assert report.headsets and not report.headsets[0].accessible
    assert "hidapi cannot see it" in report.problems[0]


def test_nothing_connected_is_not_a_problem():
    report = discover(lambda: [], lambda d: "", no_hid, lambda p: None)
    assert report.ok and any("simulated headset" in line for line in report.lines())


def test_real_probes_do_not_crash():
    report = discover()          # whatever this machine has: a report, never an exception
    assert isinstance(report.lines(), list)
