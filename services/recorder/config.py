"""Typed settings of the recorder and the replayer."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from services.recorder.topics import DEFAULT_EXCLUDE, DEFAULT_INCLUDE, check_pattern


class RecorderSettings(BaseModel):
    """How a recording is written."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    keys: list[str] = Field(default_factory=lambda: list(DEFAULT_INCLUDE))
    """key patterns to record (after the namespace)"""
    exclude: list[str] = Field(default_factory=lambda: list(DEFAULT_EXCLUDE))
    """key patterns never recorded"""
    viewer: bool = True
    """also write the Foxglove viewer channels"""
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_size: int = Field(4 << 20, ge=64 << 10, le=256 << 20)
    """uncompressed bytes per chunk"""
    flush_seconds: float = Field(1.0, gt=0.0, le=60.0)
    """longest a message waits before its chunk is written, s of wall time"""
    queue_size: int = Field(4096, ge=16, le=1 << 20)
    """messages held between the bus and the writer; beyond, messages are dropped and counted"""
    queue_bytes: int = Field(512 << 20, ge=1 << 20, le=16 << 30)
    """payload bytes held between the bus and the writer; beyond, messages are dropped and
    counted"""
    overwrite: bool = False
    """replace an existing file"""

    @field_validator("keys", "exclude")
    @classmethod
    def _patterns(cls, v: list[str]) -> list[str]:
        return [check_pattern(p) for p in v]


class ReplaySettings(BaseModel):
    """How a recording is replayed."""

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    keys: list[str] = Field(default_factory=lambda: ["sim/frame", "goal"])
    """key patterns to publish (after the namespace)"""
    lockstep: bool = False
    """one frame per controller answer"""
    rate: float = Field(1.0, gt=0.0, le=1000.0)
    """1.0 = original timing"""
    step_timeout: float = Field(10.0, gt=0.0, le=600.0)
    """lockstep: longest wait for a frame's command, s"""
    ready_timeout: float = Field(60.0, gt=0.0)
    """wait for the stack's inputs, s"""
    force: bool = False
    """replay although the schemas differ"""

    @field_validator("keys")
    @classmethod
    def _patterns(cls, v: list[str]) -> list[str]:
        return [check_pattern(p) for p in v]
