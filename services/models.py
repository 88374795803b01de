"""Every ORM model, imported in one place so Alembic and ``create_all`` see all tables."""

from .artifacts.models import Artifact
from .auth.models import ApiKey
from .campaigns.models import Campaign, CampaignFile, Shard
from .database import Base
from .robots.models import UploadedRobot
from .worker.models import StepAttempt
from .studies.models import Study, StudyCampaign

__all__ = ["ApiKey", "Artifact", "Base", "Campaign", "CampaignFile", "Shard", "StepAttempt", "Study", "StudyCampaign", "UploadedRobot"]
