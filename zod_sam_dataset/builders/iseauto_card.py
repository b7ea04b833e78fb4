"""The Iseauto-SAM card (``README.md``) and the refinement summary of its build report."""

from __future__ import annotations

import string
from pathlib import Path

import yaml

from ..splits import SPLITS
from ..taxonomy import ISEAUTO_CONDITIONS
from ..version import DatasetVersion
from .dataset_info import synthetic_origin
from .iseauto_schema import DESCRIPTION, iseauto_sam_features, label_info
from .work import BuildPlan


def refinement_summary(built: dict[str, dict]) -> dict[str, dict]:
    """Per condition and ``all``: frames, pixels added/removed and pixels per id of the manual and refined maps."""
    summary: dict[str, dict] = {}
    for record in (built[f] for f in sorted(built)):
        for group in (record["condition"], "all"):
            row = summary.setdefault(group, {"frames": 0, "added": 0, "removed": 0, "manual_pixels": [0, 0, 0], "refined_pixels": [0, 0, 0]})
            row["frames"] += 1
            row["added"] += record["refine_changes"]["added"]
            row["removed"] += record["refine_changes"]["removed"]
            for kind in ("manual", "refined"):
                row[f"{kind}_pixels"] = [a + b for a, b in zip(row[f"{kind}_pixels"], record["label_pixels"][kind])]
    order = [c for c in ISEAUTO_CONDITIONS if c in summary] + ["all"]
    return {group: summary[group] for group in order if group in summary}


def _summary_table(summary: dict[str, dict]) -> str:
    lines = ["| condition | frames | vehicle % manual -> refined | human % manual -> refined | px added | px removed |", "|---|---:|---:|---:|---:|---:|"]
    for group, row in summary.items():
        shares = [
            f"{100 * row['manual_pixels'][c] / max(sum(row['manual_pixels']), 1):.2f} -> {100 * row['refined_pixels'][c] / max(sum(row['refined_pixels']), 1):.2f}"
            for c in (1, 2)
        ]
        lines.append(f"| {group} | {row['frames']:,} | {shares[0]} | {shares[1]} | {row['added']:,} | {row['removed']:,} |")
    return "\n".join(lines)


CARD_TEMPLATE = string.Template(
    """---
$front_matter
---

# Iseauto-SAM

$description

$source_note

- Predictor: `$predictor`; refinement: prompt `$prompt`, margin $margin px, max_changes $max_changes, iterations $iterations.
- Dataset version `$version` (package $package, build fingerprint `$fingerprint`).
- Splits: $split_note $split_counts
- Label ids (`manual_label`, `refined_label`): 0 background, 1 vehicle, 2 human. `lidar_image` channels X, Y, Z
  on camera-aligned axes (X right, Y down, Z forward), `lidar_points` rows u, v (output pixels), X, Y, Z;
  both empty (null) where the frame's LiDAR pickle was missing or refused.
- $report_note

## Refinement (pixel shares of the label maps at the images' own resolution)

$summary_table

## Before and after

Panels: camera image, manual labels, refined labels, changes (white: added, magenta: removed).

$figures
"""
)


def _front_matter(plan: BuildPlan, counts: dict[str, int], split_bytes: dict, sizes: dict) -> str:
    import datasets

    features = iseauto_sam_features()
    configs, infos = [], []
    for geometry in plan.geometries:
        entry = {"config_name": geometry, **({"default": True} if geometry == plan.geometries[0] else {})}
        entry["data_files"] = [{"split": s, "path": f"data/{geometry}/{s}-*.parquet"} for s in SPLITS if counts[s]]
        configs.append(entry)
        split_dict = datasets.SplitDict()
        for s in SPLITS:
            if counts[s]:
                split_dict.add(datasets.SplitInfo(name=s, num_bytes=split_bytes[geometry][s], num_examples=counts[s]))
        info = datasets.DatasetInfo(features=features, splits=split_dict, download_size=sizes[geometry], dataset_size=sum(split_bytes[geometry].values()))
        infos.append({"config_name": geometry, **info._to_yaml_dict()})
    data = {
        "license": "mit" if plan.synthetic else "other",
        "pretty_name": "Iseauto-SAM",
        "task_categories": ["image-segmentation"],
        "task_ids": ["semantic-segmentation"],
        "tags": ["autonomous-driving", "lidar", "segment-anything", "iseauto"],
        **label_info(),
        "configs": configs,
        "dataset_info": infos,
    }
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True).rstrip("\n")


def render_card(plan: BuildPlan, counts, split_bytes, sizes, summary, figures: list[str], built: int, skipped: int, report_name: str) -> str:
    """The dataset card (``README.md``) of an Iseauto-SAM folder."""
    config = plan.build_config
    version = DatasetVersion.of_build(plan.fingerprint)
    split_note = (
        "the published Iseauto lists (`train.txt`, `validation.txt`, `test_<condition>.txt`; note that they put frames of one recording in train and test)."
        if config.split == "published"
        else f"sequence-disjoint, seeded ({config.split_seed}), fractions {list(config.split_fractions)}: no recording in two splits."
    )
    return CARD_TEMPLATE.substitute(
        front_matter=_front_matter(plan, counts, split_bytes, sizes),
        description=DESCRIPTION,
        source_note=(
            f"**This build is synthetic** ({synthetic_origin(plan.inputs, 'Iseauto')}, not real recordings); "
            "build from the released data with `zod-sam build iseauto OUT --iseauto-root DIR`."
            if plan.synthetic
            else "Source: the released Iseauto recordings; the labels are a derivative under their terms."
        ),
        predictor=config.predictor.backend,
        prompt=config.refine.prompt,
        margin=config.refine.margin,
        max_changes=config.refine.max_changes,
        iterations=config.refine.iterations,
        version=version.label,
        package=version.package,
        fingerprint=plan.fingerprint,
        split_note=split_note,
        split_counts=", ".join(f"{s} {counts[s]:,}" for s in SPLITS),
        report_note=f"{built} frames built, {skipped} skipped (reasons in `{report_name}`).",
        summary_table=_summary_table(summary),
        figures="\n".join(f"![before and after {Path(f).stem}]({f})" for f in figures) or "(no figure: the first frames were skipped)",
    )
