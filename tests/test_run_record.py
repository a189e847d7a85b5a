"""The run record: SHA-256 against the FIPS 180-2 test vectors, versions against the imported
modules, a JSON round trip, and the check that tells a changed or missing file from an
unchanged one."""

from __future__ import annotations

import json
import platform

import numpy as np
import pytest
import scipy

from identification.errors import InputFileError
from identification.outputs.run_record import (
    RunRecord,
    check_record,
    package_versions,
    record_run,
    sha256_file,
)

# FIPS 180-2, appendix B.1 and B.2, and the empty message
VECTORS = {
    b"abc": "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad",
    b"abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq":
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1",
    b"": "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855",
}


def test_sha256_matches_the_standard_vectors(tmp_path):
    for i, (message, digest) in enumerate(VECTORS.items()):
        path = tmp_path / f"m{i}"
        path.write_bytes(message)
        assert sha256_file(path) == digest


def test_sha256_of_a_million_bytes(tmp_path):
    # one million 'a': FIPS 180-2 appendix B.3
    path = tmp_path / "million"
    path.write_bytes(b"a" * 1_000_000)
    assert sha256_file(path) == "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"


def test_versions_are_those_imported():
    versions = package_versions()
    assert versions["numpy"] == np.__version__
    assert versions["scipy"] == scipy.__version__
    assert versions["python"] == platform.python_version()
    import pinocchio

    assert versions["pin"] == pinocchio.__version__
    assert set(versions) == {"delta-pin", "pin", "numpy", "scipy", "python"}


def _campaign(tmp_path):
    project = tmp_path / "calibration.toml"
    project.write_text('[robot]\nmodel = "linear_delta"\n', encoding="utf-8")
    data = tmp_path / "probe.csv"
    data.write_text("carriage_1_mm,carriage_2_mm,carriage_3_mm\n1,2,3\n", encoding="utf-8")
    return project, data


def test_record_holds_paths_hashes_sizes_and_command(tmp_path):
    project, data = _campaign(tmp_path)
    argv = ["delta-calib", "calibrate", str(project), "--json", "result.json"]
    record = record_run(project, [data, data], argv)
    assert record.project.path == str(project.resolve())
    assert record.project.sha256 == sha256_file(project)
    assert record.project.size_bytes == len(project.read_bytes())
    assert [item.path for item in record.inputs] == [str(data.resolve())]   # named twice, kept once
    assert record.command == tuple(argv)
    text = json.dumps({"record": record.to_json()})
    again = RunRecord.from_json(json.loads(text)["record"])
    assert again == record


def test_check_tells_same_changed_missing_and_version_changes(tmp_path):
    project, data = _campaign(tmp_path)
    record = record_run(project, [data], ["delta-calib"])
    check = check_record(record.to_json())
    assert check.files_unchanged and not check.version_changes and check.summary() == []

    data.write_text("carriage_1_mm,carriage_2_mm,carriage_3_mm\n1,2,3.001\n", encoding="utf-8")
    project.unlink()
    old = record.to_json()
    old["versions"]["numpy"] = "1.0.0"
    check = check_record(old)
    assert not check.files_unchanged
    assert [(f.role, f.status) for f in check.files] == [("project", "missing"), ("input", "changed")]
    assert check.files[1].current_sha256 == sha256_file(data) != record.inputs[0].sha256
    assert check.version_changes == (("numpy", "1.0.0", np.__version__),)
    summary = check.summary()
    assert summary[0] == f"project {project.resolve()}: missing (no such file)"
    assert summary[1] == f"input {data.resolve()}: changed"
    assert summary[2] == f"numpy: 1.0.0 then, {np.__version__} now"


def test_record_of_a_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputFileError, match="nowhere.csv: no such file"):
        record_run(None, [tmp_path / "nowhere.csv"], [])


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda r: r.pop("inputs"), "record.inputs is missing"),
        (lambda r: r.update(inputs={}), "record.inputs must be a list"),
        (lambda r: r["inputs"][0].update(sha256="xyz"), r"record.inputs\[0\].sha256 must be 64"),
        (lambda r: r["inputs"][0].update(size_bytes=-1), r"record.inputs\[0\].size_bytes"),
        (lambda r: r["project"].pop("path"), "record.project.path must be a file path"),
        (lambda r: r.update(versions={"numpy": 2}), "record.versions must map"),
        (lambda r: r.update(command="delta-calib calibrate"), "record.command must be a list"),
    ],
)
def test_malformed_record_names_the_field(tmp_path, mutate, message):
    project, data = _campaign(tmp_path)
    raw = record_run(project, [data], ["delta-calib"]).to_json()
    mutate(raw)
    with pytest.raises(InputFileError, match=f"result.json: {message}"):
        check_record(raw)
