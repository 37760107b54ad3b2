"""The repositories: every SQL statement of the service, one class per entity over a
:class:`~gfm_service.store.db.Database` (the same SQL serves both engines).

The services keep the business rules (validation, NotFound / Conflict, the pydantic
schemas) and the transaction boundaries: a statement that must be atomic with others
takes the caller's transaction as its first argument (``conn``, from
``db.transaction()``), so a service composes several writes in one transaction as before;
reads on their own use the database. Writes take JSON columns as documents (encoded here);
reads return rows as stored (JSON columns as text, decoded by the services with
:func:`~gfm_service.store.db.loads`) or plain values.
"""

from gfm_service.store.repositories.blobs import BlobRepository, BlobSwept
from gfm_service.store.repositories.cameras import CameraRepository
from gfm_service.store.repositories.clips import ClipRepository
from gfm_service.store.repositories.jobs import JobRepository
from gfm_service.store.repositories.leases import LeaseRepository
from gfm_service.store.repositories.storage import StorageRepository
from gfm_service.store.repositories.streams import StreamRepository
from gfm_service.store.repositories.versions import NewVersion, VersionRepository, VersionUsers

__all__ = ["BlobRepository", "BlobSwept", "CameraRepository", "ClipRepository", "JobRepository", "LeaseRepository",
           "NewVersion", "StorageRepository", "StreamRepository", "VersionRepository", "VersionUsers"]
