"""What a job's Ray task gets as its argument (which Ray's dashboard, state API and logs show):
the settings without the API tokens and with the database URL's password removed."""

from __future__ import annotations

from gfm_service.settings import Settings
from gfm_service.worker.ray_runner import task_settings_json, without_password


def test_the_task_argument_carries_no_secret():
    settings = Settings(admin_tokens=["admin-secret-123"], infer_tokens=["infer-secret-456"],
                        database_url="postgresql://gfm:hunter2-pw@db:5432/gfm?sslmode=require&password=other-pw",
                        blob_url="s3://bucket/prefix", runner="ray")
    text = task_settings_json(settings)
    for secret in ("admin-secret-123", "infer-secret-456", "hunter2-pw", "other-pw"):
        assert secret not in text
    back = Settings.model_validate_json(text)
    assert back.database_url == "postgresql://gfm@db:5432/gfm?sslmode=require"
    assert (back.blob_url, back.runner, back.admin_tokens) == ("s3://bucket/prefix", "ray", [])
    assert back.gate_config() == settings.gate_config()  # inf (the reference margin's default) included


def test_without_password_keeps_urls_that_have_none():
    assert without_password("postgresql://gfm@127.0.0.1:5432/db") == "postgresql://gfm@127.0.0.1:5432/db"
    assert without_password("postgresql://db/gfm") == "postgresql://db/gfm"
