"""Head-mounted display: HID IMU driver, orientation and head pose."""
