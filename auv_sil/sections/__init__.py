"""Every configuration default, one module per config section (see auv_sil.config).

Each section is a frozen dataclass whose fields are the keys a YAML file may set; angles are in
degrees here (config is an edge), and the code converts to radians where it reads them.
"""

from auv_sil.sections.agent import AgentConfig
from auv_sil.sections.current import CurrentConfig
from auv_sil.sections.envelope import EnvelopeConfig
from auv_sil.sections.episode import EpisodeConfig
from auv_sil.sections.estimator import EstimatorConfig
from auv_sil.sections.firmware_json import FirmwareJsonConfig
from auv_sil.sections.guidance import GuidanceConfig
from auv_sil.sections.link import LinkConfig
from auv_sil.sections.path import PathConfig
from auv_sil.sections.profile import ProfileConfig
from auv_sil.sections.recording import RecordingConfig
from auv_sil.sections.safety import SafetyConfig
from auv_sil.sections.sensors import SensorsConfig
from auv_sil.sections.sim import SimConfig
from auv_sil.sections.trainer import TrainerConfig
from auv_sil.sections.vehicle import VehicleConfig

SECTIONS: dict[str, type] = {
    "vehicle": VehicleConfig,
    "sensors": SensorsConfig,
    "current": CurrentConfig,
    "sim": SimConfig,
    "firmware_json": FirmwareJsonConfig,
    "link": LinkConfig,
    "estimator": EstimatorConfig,
    "path": PathConfig,
    "guidance": GuidanceConfig,
    "profile": ProfileConfig,
    "safety": SafetyConfig,
    "envelope": EnvelopeConfig,
    "episode": EpisodeConfig,
    "agent": AgentConfig,
    "trainer": TrainerConfig,
    "recording": RecordingConfig,
}
