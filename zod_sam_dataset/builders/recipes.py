"""The datasets zod-sam builds: :data:`RECIPES`, by the ``dataset`` field of build configs and manifests."""

from __future__ import annotations

import json
from collections.abc import Collection
from pathlib import Path

from .iseauto_sam import ISEAUTO_SAM
from .manifest import MANIFEST_NAME
from .recipe import DatasetRecipe
from .zod_recipe import ZOD_SAM

RECIPES: dict[str, DatasetRecipe] = {recipe.name: recipe for recipe in (ZOD_SAM, ISEAUTO_SAM)}


def dataset_of(folder: str | Path, column_names: Collection[str] = ()) -> DatasetRecipe:
    """The recipe of the dataset in ``folder``: its manifest's ``dataset``.

    The one fallback for a folder without a readable manifest naming a known dataset (one copied
    without it, or of an older zod-sam): the recipe whose label columns ``column_names`` all hold,
    else ZOD-SAM.
    """
    try:
        named = json.loads((Path(folder) / MANIFEST_NAME).read_text(encoding="utf-8")).get("dataset")
    except (OSError, ValueError, AttributeError):
        named = None
    if named in RECIPES:
        return RECIPES[named]
    matching = [r for r in RECIPES.values() if column_names and set(r.label_columns) <= set(column_names)]
    return matching[0] if len(matching) == 1 else ZOD_SAM
