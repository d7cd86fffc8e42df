"""A Workflow Run RO-Crate (https://w3id.org/ro/wfrun/workflow/0.5) of one study run, built with
the ``rocrate`` package: ``gcrflow crate ... --out results/crate``.

The crate directory holds copies of the workflow (``Snakefile`` as the main
``ComputationalWorkflow``, language Snakemake, with ``rules/`` and the config schema), its
inputs (the resolved study config, the sweep table) and its outputs (``study.nc``, the HTML
report), plus ``ro-crate-metadata.json``: a ``CreateAction`` (the run) whose ``instrument`` is
the workflow, ``object`` the inputs, ``result`` the outputs, with the run's parameters
(``FormalParameter`` / ``PropertyValue`` pairs) and the software versions (gcrflow, Python,
numpy, numba, xarray, netCDF4, snakemake) as ``SoftwareApplication`` entities.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import xarray as xr

__all__ = ["WFRUN_PROFILES", "write_crate"]

#: the RO-Crate profiles the crate conforms to
WFRUN_PROFILES = ("https://w3id.org/ro/wfrun/process/0.5", "https://w3id.org/ro/wfrun/workflow/0.5",
                  "https://w3id.org/workflowhub/workflow-ro-crate/1.0")
_ROOT = Path(__file__).resolve().parents[2]


def write_crate(out: str | os.PathLike, *, config: str | os.PathLike,
                table: str | os.PathLike, study: str | os.PathLike,
                report: str | os.PathLike, workflow_dir: str | os.PathLike | None = None) -> Path:
    """Write the crate of a study run to the directory ``out`` (replaced whole:
    :func:`gcrflow.io.directory.atomic_dir`) and return the path of its metadata file."""
    from rocrate.model.contextentity import ContextEntity
    from rocrate.model.softwareapplication import SoftwareApplication
    from rocrate.rocrate import ROCrate

    from gcrflow.io.directory import atomic_dir

    out = Path(out)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out}: directory {str(out.parent)!r} does not exist")
    workflow_dir = Path(workflow_dir) if workflow_dir is not None else _ROOT
    with xr.open_dataset(study) as ds:
        attrs = dict(ds.attrs)
    versions = json.loads(attrs.get("package_versions", "{}"))
    versions.setdefault("gcrflow", attrs.get("gcrflow_version", "unknown"))
    run_config = json.loads(attrs.get("config_json", "{}"))

    crate = ROCrate()
    crate.name = f"gcrflow study {attrs.get('study', '')} run"
    crate.description = attrs.get("summary", "")
    crate.root_dataset["license"] = "MIT"
    crate.root_dataset["conformsTo"] = [{"@id": p} for p in WFRUN_PROFILES]
    wf = crate.add_workflow(workflow_dir / "Snakefile", "Snakefile", main=True, lang="snakemake",
                            properties={"name": "gcrflow study workflow",
                                        "version": attrs.get("git_commit", "unknown")})
    for sub in sorted((workflow_dir / "rules").glob("*.smk")):
        wf.append_to("hasPart", crate.add_file(sub, f"rules/{sub.name}"))
    schema = workflow_dir / "params" / "schema" / "config.schema.json"
    if schema.is_file():
        crate.add_file(schema, "params/schema/config.schema.json",
                       properties={"encodingFormat": "application/schema+json"})

    inputs = [
        crate.add_file(config, "config.yaml", properties={
            "name": "resolved study config", "encodingFormat": "application/yaml"}),
        crate.add_file(table, Path(table).name, properties={
            "name": "study sweep table", "encodingFormat": "text/tab-separated-values"}),
    ]
    outputs = [
        crate.add_file(study, "study.nc", properties={
            "name": "merged study dataset", "encodingFormat": "application/x-netcdf"}),
        crate.add_file(report, "study.html", properties={
            "name": "study report", "encodingFormat": "text/html"}),
    ]
    params = []
    for key in ("study", "seed", "confining", "biaxial_states", "cbr_states"):
        if key not in run_config:
            continue
        fp = crate.add(ContextEntity(crate, f"#param-{key}", properties={
            "@type": "FormalParameter", "name": key,
            "additionalType": "Integer" if key == "seed" else "Text"}))
        wf.append_to("input", fp)
        params.append(crate.add(ContextEntity(crate, f"#pv-{key}", properties={
            "@type": "PropertyValue", "name": key, "exampleOfWork": {"@id": fp.id},
            "value": json.dumps(run_config[key])})))
    software = [crate.add(SoftwareApplication(crate, f"#software-{name}", properties={
        "name": name, "version": str(version)})) for name, version in sorted(versions.items())]
    action = crate.add_action(wf, identifier="#study-run", object=[*inputs, *params],
                              result=outputs, properties={
                                  "name": f"run of the gcrflow study {attrs.get('study', '')}",
                                  "endTime": attrs.get("created", ""),
                                  "actionStatus": "http://schema.org/CompletedActionStatus",
                                  "description": attrs.get("command", "")})
    crate.root_dataset.append_to("mentions", action)
    for sw in software:
        wf.append_to("softwareRequirements", sw)

    with atomic_dir(out) as tmp:
        crate.write(tmp)
    return out / "ro-crate-metadata.json"
