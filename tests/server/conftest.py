"""Fixtures of the REST tests over a real store (``test_records_api``, ``test_training_api``): an app
built on a ``SessionManager`` that is never started (the ``TestClient`` is not entered: no
lifespan, no session, no cell). ``test_app`` has its own ``manager`` and ``client``."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from records.store import Store
from server.app import create_app
from server.sessions import SessionManager


@pytest.fixture
def manager(tmp_path: Path) -> SessionManager:
    return SessionManager(data_dir=tmp_path)


@pytest.fixture
def store(manager: SessionManager) -> Store:
    return manager.store


@pytest.fixture
def client(manager: SessionManager) -> TestClient:
    return TestClient(create_app(manager, token=None))  # not entered: the manager never starts
