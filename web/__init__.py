"""Dashboard assets (static HTML/JS/CSS), shipped as package data and served by the service."""

from pathlib import Path

WEB_DIR = Path(__file__).resolve().parent
