"""A VRM avatar as Pliant's avatar description: its skeleton, its mass, fitted colliders.

Mass: 50 kg by default (the paper's), a number of kilograms, or `"height"`: 50 kg
scaled by the cube of the height over 1.6 m (the same body, same density, at a
different size). The gains follow from the model's inertia as for any avatar.
"""

from __future__ import annotations

from collections import OrderedDict

from pliant.shared.avatar import AvatarDescription
from pliant.shared.collider import Collider
from pliant.shared.errors import ConfigError
from pliant.shared.vrm.colliders import fit_colliders
from pliant.shared.vrm.reader import VrmAvatar

DEFAULT_MASS = 50.0  # [kg]
REFERENCE_HEIGHT = 1.6  # [m] the height DEFAULT_MASS belongs to
MAX_NAME = 32  # characters of the description's name
_CACHE_SIZE = 8
_fitted: OrderedDict[str, dict[str, Collider]] = OrderedDict()


def fitted_colliders(vrm: VrmAvatar) -> dict[str, Collider]:
    """fit_colliders of a VRM's skin, remembered by the file's hash (a fit takes seconds)."""
    if vrm.mesh is None:
        return {}
    cols = _fitted.get(vrm.sha256)
    if cols is None:
        cols = fit_colliders(vrm.skeleton, vrm.mesh)
        _fitted[vrm.sha256] = cols
        while len(_fitted) > _CACHE_SIZE:
            _fitted.popitem(last=False)
    return dict(cols)


def mass_for(height: float, mass: float | str | None) -> float:
    """Total mass [kg]: `mass` kilograms, DEFAULT_MASS if None, or scaled by "height" [m]."""
    if mass is None:
        return DEFAULT_MASS
    if mass == "height":
        return round(DEFAULT_MASS * (height / REFERENCE_HEIGHT) ** 3, 3)
    if isinstance(mass, str):
        raise ConfigError(f"mass {mass!r}: give kilograms or 'height'")
    return float(mass)


def vrm_description(
    vrm: VrmAvatar, mass: float | str | None = None, fit: bool = True
) -> AvatarDescription:
    """The avatar description of a VRM: colliders fitted to its skin where it has one
    (`fit`), else the rule colliders of its bones."""
    cols = fitted_colliders(vrm) if fit else {}
    name = vrm.source.rsplit(".", 1)[0][:MAX_NAME] or "avatar"
    return AvatarDescription(
        vrm.skeleton,
        mass_for(vrm.skeleton.height, mass),
        name,
        tuple(cols[b] for b in vrm.skeleton.names if b in cols),
        vrm.sha256,
    )
