"""drotrack-annotate: offline, browser-based semi-automatic labelling of drone video with DroTrack."""

__version__ = "0.1.0"
