"""Where the Hydra configs live: inside the installed package, or ``conf/`` of a source tree."""

from importlib import resources
from pathlib import Path


def config_dir() -> str:
    try:
        path = Path(str(resources.files("dogbo.conf")))
        if path.is_dir():
            return str(path)
    except ModuleNotFoundError:
        pass
    return str(Path(__file__).resolve().parents[2] / "conf")
