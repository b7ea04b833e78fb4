"""The dataset card (``README.md``) of a built folder: YAML front matter for the Hub and ``datasets``, and the text.

The front matter holds ``configs:`` (data files per split), ``dataset_info:`` (features, split sizes),
the license and the Hub's task tags; the text is ``zod_sam_dataset/cards/dataset_card.md`` with this build's facts
substituted (:class:`CardFacts`).
"""

from __future__ import annotations

import string
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import datasets
import yaml

from ..citation import CITATION, PAPER_URL
from ..geometry_names import SHORT_SIDE, SQUARE, geometry_kind
from ..splits import SPLITS
from ..stats import format_table
from ..taxonomy import LABEL_COLOURS, LABEL_NAMES
from ..version import DatasetVersion
from .dataset_info import HOMEPAGE, ZOD_HOMEPAGE, dataset_license, synthetic_origin
from .figures import UNPROMPTED_COLOUR
from .work import BuildPlan
from .zod_schema import label_info, zod_sam_features


@dataclass(frozen=True)
class CardFacts:
    """What the card states about one build, besides its plan.

    Attributes:
        counts: split -> frames.
        split_bytes: config -> split -> uncompressed bytes of its rows (``num_bytes``).
        download_sizes: config -> bytes of its Parquet files on disk.
        table: Table I (:func:`..stats.table_one`) of ``stats_config``.
        stats_config: the config Table I was measured on.
        version: the dataset version (package version + build fingerprint).
        figures: the figure paths, relative to the folder.
        built: frames built.
        skipped: frames skipped.
        report_name: the build report's file name.
        quality: the triage quality summary (:func:`..triage.summary.quality_table`), None to leave the section out.
    """

    counts: dict[str, int]
    split_bytes: dict[str, dict[str, int]]
    download_sizes: dict[str, int]
    table: dict[str, dict]
    stats_config: str
    version: DatasetVersion
    figures: list[str]
    built: int
    skipped: int
    report_name: str
    quality: dict | None = None


def _size_category(frames: int) -> str:
    return "n<1K" if frames < 1000 else "1K<n<10K" if frames < 10000 else "10K<n<100K"


def front_matter(plan: BuildPlan, facts: CardFacts) -> str:
    """The card's YAML (without the ``---`` fences)."""
    features = zod_sam_features()
    configs, infos = [], []
    for geometry in plan.geometries:
        entry = {"config_name": geometry, "version": facts.version.package}  # datasets: builder.info.version
        if geometry_kind(geometry, plan.build_config.geometry) == SHORT_SIDE or len(plan.geometries) == 1:
            entry["default"] = True
        entry["data_files"] = [{"split": s, "path": f"data/{geometry}/{s}-*.parquet"} for s in SPLITS if facts.counts[s]]
        configs.append(entry)
        split_dict = datasets.SplitDict()
        for s in SPLITS:
            if facts.counts[s]:
                split_dict.add(datasets.SplitInfo(name=s, num_bytes=facts.split_bytes[geometry][s], num_examples=facts.counts[s]))
        info = datasets.DatasetInfo(
            features=features,
            splits=split_dict,
            download_size=facts.download_sizes[geometry],
            dataset_size=sum(facts.split_bytes[geometry].values()),
        )
        infos.append({"config_name": geometry, **info._to_yaml_dict()})
    data = {
        "license": dataset_license(plan.synthetic),
        "pretty_name": "ZOD-SAM",
        "dataset_version": facts.version.label,
        "package_version": facts.version.package,
        "build_fingerprint": facts.version.fingerprint,
        "task_categories": ["image-segmentation"],
        "task_ids": ["semantic-segmentation"],
        "size_categories": [_size_category(sum(facts.counts.values()))],
        "tags": ["autonomous-driving", "lidar", "segment-anything", "zod"],
        **label_info(),  # id2label, label columns, conditions, each training preset's remap
        "configs": configs,
        "dataset_info": infos,
    }
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True).rstrip("\n")


def _predictor_note(plan: BuildPlan) -> str:
    """Step 2 of the card's annotation process: which predictor made the masks, with its version."""
    predictor = plan.build_config.predictor
    if predictor.backend == "sam":
        digests = sorted(plan.weights.values())
        checkpoint = f", checkpoint sha256 `{digests[0]}`" if digests else ""
        return (
            f"Segment Anything (`segment-anything`, model `{predictor.sam_model}`{checkpoint}), one box prompt "
            f"per mask at a working resolution of long side {predictor.working_long_side}, single-mask output, "
            "mask = logits > 0; SAM's predicted IoU is kept as the prompt's `score`."
        )
    if predictor.backend == "grabcut":
        return "OpenCV GrabCut initialised with each box. **Not SAM**: a baseline (and the embedded default's predictor)."
    return "the filled box itself. **Not SAM**: the lower bound of label quality."


def _acceptance_note(plan: BuildPlan, facts: CardFacts) -> str:
    if plan.split_mode == "curated":
        return (
            "The frames are the published ZOD-SAM lists: the authors ran their pipeline on over 100,000 ZOD "
            "frames and kept a 2,300-frame subset by manual review (a 36 % acceptance rate, as the paper "
            "reports). This build re-labels those frames; it does not repeat the review."
        )
    return (
        f"No review: every planned frame that could be built is included ({facts.built} built, {facts.skipped} "
        f"skipped, reasons in `{facts.report_name}`). The reviewed subset is `--frames curated`."
    )


def _subset_risk(plan: BuildPlan) -> str:
    if plan.split_mode == "curated":
        return (
            "The curated frames were kept by a human review of the automatic labels, so frames on which SAM "
            "did well are over-represented, and the mix of conditions follows what was accepted, not the road's."
        )
    return "These frames were not reviewed: failed masks are in the data, at the rate SAM fails on them."


def _license_note(plan: BuildPlan) -> str:
    if plan.synthetic:
        return (
            "This build holds no ZOD data: its images and boxes were generated by zod-sam-dataset, and it is "
            "licensed MIT like the package."
        )
    return (
        f"The images and boxes are ZOD's, which is licensed CC BY-SA 4.0 ([ZOD]({ZOD_HOMEPAGE}); the "
        "`Zenseact/ZOD` dataset card on the Hugging Face Hub). These labels are derived from them and shared "
        "under the same license, CC BY-SA 4.0: attribute ZOD and the paper, and share adaptations alike. The "
        "code that built them is MIT-licensed."
    )


def _figure_legend() -> str:
    """A Markdown table of the figure colours: one row per label id drawn, plus never-prompted boxes."""
    rows = ["| colour (RGB) | class |", "|---|---|"]
    rows += [f"| {tuple(int(c) for c in LABEL_COLOURS[i])} | {name} |" for i, name in enumerate(LABEL_NAMES) if i >= 2]
    rows.append(f"| {UNPROMPTED_COLOUR} | a raw box of a class that is never prompted (left panel only) |")
    return "\n".join(rows)


def _quality_section(facts: CardFacts) -> str:
    """The card's "Label quality (triage)" section: frame quality per condition and class, and its plot."""
    if facts.quality is None:
        return ""
    from ..triage.summary import format_quality

    return (
        "## Label quality (triage)\n\n"
        f"Frame quality of every frame (`{facts.quality['geometry']}`, the `{facts.quality['predictor']}` predictor), estimated "
        "by `zod-sam triage` from the quality signals stored with each prompt and the unprompted boxes (docs/method.md section 11, built-in weights "
        "fitted on synthetic truth): per condition, and per class over the frames holding a mask of it; "
        f"\"below threshold\" is the share under the default accept threshold {facts.quality['threshold']}. It ranks frames "
        "for review; it is not a measured label accuracy. `zod-sam triage OUT --output REVIEW/` lists every frame, worst first.\n\n"
        f"{format_quality(facts.quality)}\n\n"
        "![histograms of frame quality per condition, 0 to 1, the accept threshold as a vertical line](figures/quality.png)\n\n"
    )


def render_card(plan: BuildPlan, facts: CardFacts) -> str:
    """The whole ``README.md`` text of the folder (front matter and body)."""
    template = string.Template((resources.files("zod_sam_dataset.cards") / "dataset_card.md").read_text(encoding="utf-8"))
    config = plan.build_config
    geometry_rows = {
        SHORT_SIDE: f"short side {config.geometry.output_short_side}, aspect kept (the released geometry)",
        SQUARE: f"{config.geometry.square_size}x{config.geometry.square_size} squashed (what training and the paper's statistics use)",
    }
    split_rows = ["| split | frames |", "|---|---:|"] + [f"| {s} | {facts.counts[s]:,} |" for s in SPLITS]
    source_note = (
        f"**This build is synthetic** ({synthetic_origin(plan.inputs, 'ZOD')}, not real recordings); "
        "build from real ZOD with `zod-sam build zod OUT --zod-root DIR`."
        if plan.synthetic
        else "Source: ZOD Frames (CC BY-SA 4.0); these labels are a derivative under the same license."
    )
    split_note = (
        "the published ZOD-SAM lists (`train.txt`, `validation.txt`, `test_<condition>.txt`)."
        if plan.split_mode == "curated"
        else f"seeded ({config.split_seed}) split {config.split_fractions}, stratified by condition and rarest object class."
    )
    figures = "\n".join(f"![pipeline figure of frame {Path(f).stem}: raw boxes, kept prompts, fused labels]({f})" for f in facts.figures)
    return template.substitute(
        front_matter=front_matter(plan, facts),
        predictor=config.predictor.backend,
        predictor_note=_predictor_note(plan),
        acceptance_note=_acceptance_note(plan, facts),
        subset_risk=_subset_risk(plan),
        anonymization=config.source.anonymization,
        source_note=source_note,
        license=dataset_license(plan.synthetic),
        license_note=_license_note(plan),
        homepage=HOMEPAGE,
        paper_url=PAPER_URL,
        zod_homepage=ZOD_HOMEPAGE,
        package_version=facts.version.package,
        dataset_version=facts.version.label,
        tag=facts.version.tag,
        fingerprint=facts.version.fingerprint,
        geometry_table="\n".join(f"| `{g}` | {geometry_rows[geometry_kind(g, config.geometry)]} |" for g in plan.geometries),
        split_table="\n".join(split_rows),
        split_note=split_note,
        label_ids=", ".join(f"{i} {name}" for i, name in enumerate(LABEL_NAMES)),
        stats_config=facts.stats_config,
        stats_table=format_table(facts.table),
        quality_section=_quality_section(facts),
        figure_legend=_figure_legend(),
        figures=figures or "(no figure: the first frames were skipped)",
        report_note=f"{facts.built} frames built, {facts.skipped} skipped (reasons in `{facts.report_name}`).",
        citation=CITATION,
    ).rstrip("\n") + "\n"
