#!/usr/bin/env python3
"""bench/vtk_render.py DIR — the VTK side of bench/render_bench.cc.

Renders what render_bench rendered, with VTK's CPU ray caster (vtkFixedPointVolumeRayCastMapper),
from the inputs render_bench wrote to DIR/cases.json: the raw voxels (x fastest, native byte
order), the transfer-function control points in data units, the image size, sample distance,
lighting and orbit. For each run it renders one warm-up frame (which includes VTK's gradient
precomputation) and then the timed frames, timing only vtkRenderWindow.Render().

Each run is rendered by a child process of its own (DIR --run ID), tried twice, so that a VTK abort
loses one run at most. Prints one JSON object per line on stdout:
  {"vtk_version": "9.1.0", "render_window": "vtkXOpenGLRenderWindow"}
  {"id": "a-linear-t2", "ok": true, "median_ms": ..., "min_ms": ..., "max_ms": ...,
   "first_frame_ms": ..., "coverage": ...}
or, when VTK cannot be used at all, {"unavailable": "why"} and exit status 0, so that the
benchmark table says "VTK: unavailable (why)" instead of failing. A run that fails on its own is
{"id": ..., "ok": false, "reason": ...}.

The camera matches volume/view.cc: the volume's centre at the focal point, a perspective camera
with a 30 degree vertical view angle at the distance where the bounding sphere of the volume box
(dims * spacing) just fits, eye on the -y side at azimuth 0 turning about +z, raised by the
volume's elevation, +z up (or -z for a volume rendered with a 180 degree roll). A volume may
bring its own lighting and opacity unit distance.

Set SHASTRA_BENCH_SNAPSHOTS=1 to write DIR/vtk-ID.png of each run's first timed frame.
"""
import json
import math
import os
import statistics
import sys
import time


def emit(obj):
    print(json.dumps(obj), flush=True)


def unavailable(reason):
    emit({"unavailable": reason})
    sys.exit(0)


def run_each_alone(directory, spec):
    """Runs every run in a child process of its own (vtk_render.py DIR --run ID), once more when
    the child dies without an answer: VTK aborts the whole process when its X connection fails
    ("bad X server connection"), which must cost one run, not the rest."""
    import subprocess
    for run in spec["runs"]:
        answer = None
        reason = ""
        for attempt in range(2):
            child = subprocess.run([sys.executable, os.path.abspath(__file__), directory, "--run", run["id"]],
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            sys.stderr.write(child.stderr)
            for line in child.stdout.splitlines():
                try:
                    obj = json.loads(line)
                except ValueError:
                    continue
                if "unavailable" in obj:
                    emit(obj)
                    return
                if obj.get("id") == run["id"]:
                    answer = obj
                elif "vtk_version" in obj and attempt == 0:
                    emit(obj)
            if answer is not None:
                break
            reason = "the VTK process ended with status %d and no answer" % child.returncode
        emit(answer if answer is not None else {"id": run["id"], "ok": False, "reason": reason})


def main():
    if len(sys.argv) not in (2, 4) or (len(sys.argv) == 4 and sys.argv[2] != "--run"):
        print("usage: vtk_render.py DIR [--run ID]  (DIR holds cases.json written by render_bench)", file=sys.stderr)
        sys.exit(2)
    directory = sys.argv[1]
    only = sys.argv[3] if len(sys.argv) == 4 else None
    try:
        with open(os.path.join(directory, "cases.json")) as f:
            spec = json.load(f)
    except (OSError, ValueError) as e:
        unavailable("cannot read %s/cases.json: %s" % (directory, e))
    if only is None:
        run_each_alone(directory, spec)
        return
    spec["runs"] = [r for r in spec["runs"] if r["id"] == only]

    try:
        import numpy as np
    except ImportError as e:
        unavailable("numpy cannot be imported by %s: %s (Debian: python3-numpy)" % (sys.executable, e))
    try:
        import vtkmodules.all as vtk
        from vtkmodules.util import numpy_support
    except ImportError:
        try:
            import vtk
            from vtk.util import numpy_support
        except ImportError as e:
            unavailable("vtk cannot be imported by %s: %s (Debian: python3-vtk9)" % (sys.executable, e))

    # An X-based render window aborts the process without a display; say so instead.
    probe = vtk.vtkRenderWindow()
    window_class = probe.GetClassName()
    if window_class == "vtkXOpenGLRenderWindow" and not os.environ.get("DISPLAY"):
        unavailable("VTK's render window (%s) needs an X display and DISPLAY is not set; "
                    "run under xvfb-run -a (Debian: xvfb)" % window_class)
    del probe
    emit({"vtk_version": vtk.vtkVersion.GetVTKVersion(), "render_window": window_class})

    width, height = spec["width"], spec["height"]
    frames = spec["frames"]
    rotate = spec["rotate_degrees"]
    half_fov = math.radians(spec["view_angle"]) / 2
    light = spec["lighting"]
    snapshots = os.environ.get("SHASTRA_BENCH_SNAPSHOTS") == "1"

    volumes = {}
    wanted = set(r["volume"] for r in spec["runs"])
    for v in spec["volumes"]:
        if v["key"] not in wanted:
            continue
        dtype = {"u8": np.uint8, "u16": np.uint16, "i16": np.int16, "f32": np.float32}[v["type"]]
        nx, ny, nz = v["dims"]
        voxels = np.fromfile(os.path.join(directory, v["file"]), dtype=dtype)
        if voxels.size != nx * ny * nz:
            emit({"unavailable": "%s holds %d voxels, expected %d" % (v["file"], voxels.size, nx * ny * nz)})
            return
        image = vtk.vtkImageData()
        image.SetDimensions(nx, ny, nz)
        image.SetSpacing(*v["spacing"])
        image.SetOrigin(0, 0, 0)
        array = numpy_support.numpy_to_vtk(voxels, deep=True)  # x fastest, as render_bench wrote it
        array.SetName("scalars")
        image.GetPointData().SetScalars(array)
        volumes[v["key"]] = (v, image)

    for run in spec["runs"]:
        try:
            emit(render_run(vtk, np, numpy_support, run, volumes[run["volume"]], width, height, frames, rotate, half_fov,
                            light, spec["sample_distance"], snapshots, directory))
        except Exception as e:  # one failed run must not hide the others
            emit({"id": run["id"], "ok": False, "reason": "%s: %s" % (type(e).__name__, str(e)[:200])})


def render_run(vtk, np, numpy_support, run, volume, width, height, frames, rotate, half_fov, light, sample_distance,
               snapshots, directory):
    v, image = volume
    nx, ny, nz = v["dims"]
    sx, sy, sz = v["spacing"]

    opacity = vtk.vtkPiecewiseFunction()
    for value, alpha in v["opacity"]:
        opacity.AddPoint(value, alpha)
    color = vtk.vtkColorTransferFunction()
    for value, r, g, b in v["color"]:
        color.AddRGBPoint(value, r, g, b)

    prop = vtk.vtkVolumeProperty()
    prop.SetScalarOpacity(opacity)
    prop.SetColor(color)
    # Our opacities are per (smallest) voxel spacing, corrected for the step: the same as VTK's
    # unit distance.
    prop.SetScalarOpacityUnitDistance(v.get("unit_distance", min(sx, sy, sz)))
    light = v.get("lighting", light)
    if run["interpolation"] == "nearest":
        prop.SetInterpolationTypeToNearest()
    else:
        prop.SetInterpolationTypeToLinear()
    prop.ShadeOn()
    prop.SetAmbient(light["ambient"])
    prop.SetDiffuse(light["diffuse"])
    prop.SetSpecular(light["specular"])
    prop.SetSpecularPower(light["specular_power"])

    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(image)
    mapper.SetNumberOfThreads(run["threads"])
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetLockSampleDistanceToInputSpacing(0)
    mapper.SetSampleDistance(sample_distance * min(sx, sy, sz))
    mapper.SetInteractiveSampleDistance(sample_distance * min(sx, sy, sz))
    mapper.SetImageSampleDistance(1.0)  # one ray per pixel, as ours

    actor = vtk.vtkVolume()
    actor.SetMapper(mapper)
    actor.SetProperty(prop)

    renderer = vtk.vtkRenderer()
    renderer.SetBackground(0, 0, 0)
    renderer.AddVolume(actor)
    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.SetSize(width, height)
    window.AddRenderer(renderer)

    # volume/view.cc: voxel i sits at (i - (n-1)/2) * spacing, the box is one voxel larger than the
    # centres' span, and the eye is where the box's bounding sphere fills the vertical view angle.
    centre = ((nx - 1) / 2 * sx, (ny - 1) / 2 * sy, (nz - 1) / 2 * sz)
    radius = 0.5 * math.sqrt((nx * sx) ** 2 + (ny * sy) ** 2 + (nz * sz) ** 2)
    distance = radius / math.sin(half_fov)
    camera = renderer.GetActiveCamera()
    camera.SetViewAngle(math.degrees(2 * half_fov))
    camera.SetFocalPoint(*centre)
    view_up = v.get("view_up", [0, 0, 1])
    camera.SetViewUp(*view_up)
    azimuth0 = v.get("azimuth0", 0.0)
    el = math.radians(v.get("elevation", 0.0))

    def place(frame):
        az = math.radians(azimuth0 + frame * rotate)
        camera.SetPosition(centre[0] + distance * math.cos(el) * math.sin(az),
                           centre[1] - distance * math.cos(el) * math.cos(az), centre[2] + distance * math.sin(el))
        camera.SetViewUp(*view_up)
        camera.OrthogonalizeViewUp()
        renderer.ResetCameraClippingRange()

    place(0)
    t = time.perf_counter()
    window.Render()  # warm-up: gradients, tables, GL context
    first_ms = 1e3 * (time.perf_counter() - t)

    times = []
    coverage = 0.0
    for f in range(frames):
        place(f)
        t = time.perf_counter()
        window.Render()
        times.append(1e3 * (time.perf_counter() - t))
        if f == 0:
            grab = vtk.vtkWindowToImageFilter()
            grab.SetInput(window)
            grab.ReadFrontBufferOff()
            grab.Update()
            pixels = numpy_support.vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars())
            coverage = float(np.count_nonzero(pixels[:, :3].max(axis=1))) / pixels.shape[0]
            if snapshots:
                writer = vtk.vtkPNGWriter()
                writer.SetFileName(os.path.join(directory, "vtk-%s.png" % run["id"]))
                writer.SetInputConnection(grab.GetOutputPort())
                writer.Write()
    window.Finalize()
    return {"id": run["id"], "ok": True, "median_ms": statistics.median(times), "min_ms": min(times),
            "max_ms": max(times), "first_frame_ms": first_ms, "coverage": coverage, "frames": frames,
            "threads": run["threads"], "interpolation": run["interpolation"]}


if __name__ == "__main__":
    main()
