"""Cameras (UVC, ZED 2, Luxonis OAK, fake): JPEG frames with honest capture timestamps."""

from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.driver import CameraDriver
from sovkit.drivers.camera.source import BACKENDS, CapturedFrame, FrameSource, source_class
from sovkit.drivers.camera.stream import CameraRecords

__all__ = ["BACKENDS", "CameraConfig", "CameraDriver", "CameraRecords", "CapturedFrame", "FrameSource", "source_class"]
