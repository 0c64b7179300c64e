"""The numbers of two URDF documents, for tests/tests/shipped_robots.rs.

Usage: urdf_numbers.py OURS_URDF DISTRIBUTION VERSION PATH_SUFFIX

Finds the file PATH_SUFFIX among the files the installed distribution
DISTRIBUTION (which must be version VERSION) recorded at install time
(importlib.metadata, the wheel's RECORD), checks its sha256 against that
record, and prints one JSON document: the package file's path, and for it and
for OURS_URDF every joint (type, parent, child, <origin xyz rpy>, <axis xyz>,
<limit lower upper effort velocity>, <dynamics damping friction>) and every link's
<inertial> (<origin xyz rpy>, <mass value>, <inertia ixx ixy ixz iyy iyz izz>), as
read by xml.etree.ElementTree: a missing element is null, a missing attribute
null. A missing distribution, a wrong version or a missing or altered file
ends the script with a message naming the package.
"""
import base64
import hashlib
import importlib.metadata as md
import json
import sys
import xml.etree.ElementTree as ET


def package_file(dist_name, version, suffix):
    need = f"{dist_name}=={version} (tests/python/requirements.txt)"
    try:
        dist = md.distribution(dist_name)
    except md.PackageNotFoundError:
        sys.exit(f"the Python package {dist_name} is not installed in {sys.prefix}: install {need}")
    if dist.version != version:
        sys.exit(f"the Python package {dist_name} is version {dist.version}, not {version}: install {need}")
    hits = [f for f in (dist.files or []) if str(f).replace("\\", "/").endswith(suffix)]
    if len(hits) != 1:
        sys.exit(f"the Python package {dist_name} {version} records {len(hits)} files ending in {suffix}, expected 1: reinstall {need}")
    rec = hits[0]
    path = dist.locate_file(rec)
    try:
        data = open(path, "rb").read()
    except OSError as e:
        sys.exit(f"{path} of the Python package {dist_name} cannot be read ({e}): reinstall {need}")
    if rec.hash is not None:
        digest = base64.urlsafe_b64encode(hashlib.new(rec.hash.mode, data).digest()).rstrip(b"=").decode()
        if digest != rec.hash.value:
            sys.exit(f"{path} differs from the file the Python package {dist_name} {version} installed (its RECORD hash): reinstall {need}")
    return str(path)


def floats(elem, attr, count):
    """The attribute's numbers, or None when the element or attribute is absent."""
    if elem is None or elem.get(attr) is None:
        return None
    v = [float(x) for x in elem.get(attr).split()]
    if len(v) != count:
        sys.exit(f"<{elem.tag} {attr}=\"{elem.get(attr)}\">: {len(v)} numbers, expected {count}")
    return v


def numbers(path):
    root = ET.parse(path).getroot()
    joints = {}
    for j in root.findall("joint"):
        origin, axis, limit, dyn = (j.find(t) for t in ("origin", "axis", "limit", "dynamics"))
        joints[j.get("name")] = {
            "type": j.get("type"),
            "parent": j.find("parent").get("link"),
            "child": j.find("child").get("link"),
            "origin_xyz": floats(origin, "xyz", 3),
            "origin_rpy": floats(origin, "rpy", 3),
            "axis": floats(axis, "xyz", 3),
            "limit": None if limit is None else [floats(limit, a, 1) for a in ("lower", "upper", "effort", "velocity")],
            "dynamics": None if dyn is None else [floats(dyn, a, 1) for a in ("damping", "friction")],
        }
    links = {}
    for link in root.findall("link"):
        inertial = link.find("inertial")
        if inertial is None:
            links[link.get("name")] = None
            continue
        origin, mass, inertia = (inertial.find(t) for t in ("origin", "mass", "inertia"))
        links[link.get("name")] = {
            "origin_xyz": floats(origin, "xyz", 3),
            "origin_rpy": floats(origin, "rpy", 3),
            "mass": floats(mass, "value", 1),
            "inertia": None if inertia is None else [floats(inertia, a, 1) for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")],
        }
    return {"robot": root.get("name"), "joints": joints, "links": links}


def main():
    ours, dist_name, version, suffix = sys.argv[1:5]
    theirs = package_file(dist_name, version, suffix)
    print(json.dumps({"package_urdf": theirs, "package": numbers(theirs), "ours": numbers(ours)}))


if __name__ == "__main__":
    main()
