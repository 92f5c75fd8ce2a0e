"""Command-line entry points: the Hydra apps (``dogbo-run``, ``dogbo-map``, ``dogbo-elites``,
``dogbo-sim``, ``dogbo-report``) and ``dogbo`` (``dogbo diagnose``). Wiring only, no algorithms."""

try:  # the apps need the `all` extra: say so instead of a bare ModuleNotFoundError
    import hydra  # noqa: F401
    import mujoco  # noqa: F401
    import pandas  # noqa: F401
except ModuleNotFoundError as err:  # pragma: no cover - exercised by a core-only install
    raise ModuleNotFoundError(
        f"dogbo's command-line apps need {err.name!r}, which the core install leaves out: pip install 'dogbo[all]'",
        name=err.name,
    ) from err
