"""The simulator node's scenes (vs_sim.node_scenes.base.SimScene), by the name ``scene`` takes."""
from vs_sim.node_scenes.blobs import BlobsScene
from vs_sim.node_scenes.icaro import IcaroNodeScene
from vs_sim.node_scenes.marco import MarcoScene
from vs_sim.node_scenes.nxc100 import Nxc100NodeScene
from vs_sim.node_scenes.stereo_ibvs import StereoIbvsScene

SCENES = {"blobs": BlobsScene, "marco": MarcoScene, "nxc100": Nxc100NodeScene, "stereo_ibvs": StereoIbvsScene,
          "icaro": IcaroNodeScene}
