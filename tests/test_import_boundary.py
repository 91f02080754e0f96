import subprocess
import sys


def test_core_imports_no_heavy_frameworks():
    code = ("import sys; import sitepose.core.kinematics, sitepose.core.skeleton, sitepose.core.camera, "
            "sitepose.core.transforms, sitepose.core.machines, sitepose.core.poses;"
            "bad = [m for m in ('torch', 'open3d', 'mediapipe', 'pupil_apriltags', 'apriltag') if m in sys.modules];"
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
