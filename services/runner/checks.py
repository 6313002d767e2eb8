"""What ``semnav run`` checks before its stack starts: the settings its services receive."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from services.foundation.registry import SERVICES
from services.foundation.scenario import Scenario, scenario_path
from services.runner.config import RUN_MODELS, RunSettings, SetsError, check_sets
from services.runner.stack import service_settings, stack_services
from services.runtime import SettingsError


def check_service_settings(settings: RunSettings, scenario: Scenario, out: Path) -> None:
    """Refuse a run whose services would refuse their settings, before anything starts.

    What is checked is what each service of the run's stack will receive
    (:func:`services.runner.stack.service_settings`: the scenario's ``[settings.<service>]``,
    class table and colours, then the run's own settings, then ``settings.set``), and every
    service ``settings.set`` names. A refused field is named as the user wrote it: ``--set
    controller.horizon``, or ``FILE: settings.controller.gama_bar`` for the scenario file's.

    Raises:
        SettingsError: one line naming every refused field.
    """
    received = service_settings(settings, scenario, out)
    names = (*stack_services(settings, set(SERVICES)), *settings.set)
    try:
        check_sets({svc: received.get(svc, {}) for svc in names}, RUN_MODELS)
    except SetsError as exc:
        raise SettingsError(
            "; ".join(_named(settings, scenario, *p) for p in exc.problems)
        ) from None


def _covers(field: str, keys: Iterable[str]) -> bool:
    return any(field == k or field.startswith(f"{k}.") for k in keys)


def _named(settings: RunSettings, scenario: Scenario, svc: str, field: str, reason: str) -> str:
    """One refused setting, named where the user gave it: ``--set``, else the scenario file."""
    where = f"{svc}.{field}" if field else svc
    given = settings.set.get(svc)
    if given is not None and (svc not in RUN_MODELS or _covers(field, given)):
        return f"--set {where}: {reason}"  # checked first: a --set wins over the scenario's
    if _covers(field, scenario.settings.service(svc)):
        return f"{scenario_path(settings.scenario)}: settings.{where}: {reason}"
    return f"{where}: {reason}"
