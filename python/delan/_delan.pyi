"""Type stubs of the extension module delan._delan (re-exported by ``delan``)."""
from os import PathLike
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike
Array = npt.NDArray[np.float64]
StrPath = Union[str, PathLike[str]]

__version__: str

class Dataset:
    """Trajectories of q, qd, qdd, tau, each (len, n_dof); the attributes concatenate them
    as new read-only arrays (copies). Picklable."""

    @staticmethod
    def from_npz(path: StrPath) -> Dataset:
        """An .npz of <label>/<field>.npy members (or an .mcap recording), as `delan train --data`."""
    @staticmethod
    def from_csv(
        paths: Union[StrPath, Sequence[StrPath]],
        columns: str,
        header: bool = False,
        delimiter: str = "auto",
        rate: str = "auto",
        sg_window: Optional[int] = None,
        sg_order: int = ...,
        qdd_from: str = "q",
    ) -> Dataset:
        """CSV logs as `delan import` reads them (columns: "q=A:B,tau=C:D[,qd=..][,qdd=..][,t=COL]")."""
    @staticmethod
    def from_arrays(
        q: Union[ArrayLike, Sequence[ArrayLike]],
        qd: Union[ArrayLike, Sequence[ArrayLike]],
        tau: Union[ArrayLike, Sequence[ArrayLike]],
        qdd: Optional[Union[ArrayLike, Sequence[ArrayLike]]] = None,
        labels: Optional[Sequence[str]] = None,
        rate_hz: Optional[float] = None,
    ) -> Dataset:
        """(len, n) arrays, or lists of them (one per trajectory); a missing qdd is estimated as `delan import` does."""
    def split(
        self, test: Optional[Sequence[str]] = None, test_tail: Optional[float] = None
    ) -> tuple[Dataset, Dataset]:
        """(train, test): by trajectory labels, or the last fraction of every trajectory."""
    def save_npz(self, path: StrPath, compress: bool = False, force: bool = False) -> None:
        """Writes the dataset as an .npz."""
    @property
    def labels(self) -> list[str]: ...
    @property
    def n_dof(self) -> int: ...
    @property
    def q(self) -> Array:
        """Joint positions, (N, n_dof)."""
    @property
    def qd(self) -> Array:
        """Joint velocities, (N, n_dof)."""
    @property
    def qdd(self) -> Array:
        """Joint accelerations, (N, n_dof)."""
    @property
    def tau(self) -> Array:
        """Joint torques, (N, n_dof)."""
    @property
    def lengths(self) -> list[int]:
        """Samples per trajectory, in order."""
    def trajectory(self, label: str) -> Dataset:
        """The trajectory `label` as a Dataset of its own (KeyError when absent)."""
    @property
    def truth(self) -> Optional[dict[str, Array]]:
        """Ground truth where the data holds it: inertial (npz m), coriolis (c), gravity (g), each (N, n_dof), and mass_matrix (H, (N, n_dof, n_dof)) where recorded; None otherwise."""
    def __len__(self) -> int: ...
    def __reduce__(self) -> tuple[Callable[..., Dataset], tuple[Any, ...]]: ...

class Model:
    """A DeLaN, FF-NN or fitted baseline; the CLI's checkpoint format both ways."""

    def inverse(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> Array:
        """tau = f^-1(q, qd, qdd): (N, n) in, (N, n) out (or one (n,) sample)."""
    def decompose(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> dict[str, Array]:
        """A DeLaN's torque, inertial, coriolis, gravity and, with a non-conservative prior, non_conservative and its named parts; ValueError for any other kind."""
    def forward(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike) -> Array:
        """qdd = H(q)^-1 (tau - c - g - tau_nc) (a DeLaN)."""
    def rollout(
        self, q0: ArrayLike, qd0: ArrayLike, tau: ArrayLike, dt: float, integrator: str = "rk4"
    ) -> tuple[Array, Array]:
        """The forward dynamics integrated from (q0, qd0) under tau (T, B, n) or (T, n) with "euler", "symplectic-euler" or "rk4": (q, qd), each (T + 1, B, n) or (T + 1, n)."""
    def rollout_canonical(
        self, q0: ArrayLike, p0: ArrayLike, tau: ArrayLike, dt: float, integrator: str = "rk4"
    ) -> tuple[Array, Array]:
        """Hamilton's equations integrated on (q, p) for a model of H(q, p) (hamiltonian, blackbox-hamiltonian): (q, p), shapes as `rollout`."""
    def momentum(self, q: ArrayLike, qd: ArrayLike) -> Array:
        """p = dL/dqd (q, qd), (N, n), of a model of H(q, p)."""
    def velocity(self, q: ArrayLike, p: ArrayLike) -> Array:
        """qd = dH/dp (q, p), (N, n), of a model of H(q, p): the inverse of `momentum`."""
    def mass_matrix(self, q: ArrayLike) -> Array:
        """H(q), (N, n, n) (a DeLaN)."""
    def energy(self, q: ArrayLike, qd: ArrayLike) -> dict[str, Union[Array, float]]:
        """kinetic T = 1/2 qd^T H qd; potential V(q) and total T + V where the prior has a potential; (N,) arrays, or floats for one (n,) sample."""
    def evaluate(self, dataset: Dataset) -> dict[str, Any]:
        """The metrics dict of `delan eval --json`'s `test`: torque_mse summed over joints, torque_mse_per_joint, power_mse; inertial/coriolis/gravity_mse None without ground truth or a decomposition (any kind but a DeLaN)."""
    def save(self, path: StrPath, force: bool = False) -> None:
        """Writes a checkpoint directory as `delan train --out` does."""
    def predictor(self) -> Predictor:
        """The allocation-free real-time predictor (f64, one sample per call)."""
    @property
    def n_dof(self) -> int: ...
    @property
    def kind(self) -> str:
        """delan, ffnn or the baseline kind."""
    @property
    def dtype(self) -> str:
        """f32 or f64."""
    @property
    def config(self) -> dict[str, Any]:
        """The model configuration (config.json's `model`)."""
    @property
    def result(self) -> Optional[dict[str, Any]]:
        """`delan train --json`'s object (None when loaded without result.json)."""
    def __reduce__(self) -> tuple[Callable[..., Model], tuple[dict[str, bytes]]]:
        """Pickling: the checkpoint's files in memory; predictions after a round trip are exact."""

class Predictor:
    """The real-time predictor of a model: one sample as (n,) float64 arrays."""

    def inverse(
        self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike, out: Optional[Array] = None
    ) -> Array:
        """tau for one sample, into `out` when given."""
    @property
    def n_dof(self) -> int: ...

class Robot:
    """Rigid-body dynamics of a bundled robot or a URDF: M(q) qdd + c(q, qd) + g(q) = tau."""

    @staticmethod
    def by_name(name: str) -> Robot:
        """two-link, two-link-g3, wam7, panda."""
    @staticmethod
    def from_urdf(
        path: StrPath,
        base_link: Optional[str] = None,
        lock: Sequence[str] = (),
        gravity: Optional[Sequence[float]] = None,
    ) -> Robot: ...
    def rnea(self, q: ArrayLike, qd: ArrayLike, qdd: ArrayLike) -> Array:
        """Inverse dynamics tau (RNEA)."""
    def crba(self, q: ArrayLike) -> Array:
        """Mass matrix M(q) (CRBA), (n, n) per sample."""
    def aba(self, q: ArrayLike, qd: ArrayLike, tau: ArrayLike) -> Array:
        """Forward dynamics qdd (ABA)."""
    def gravity(self, q: ArrayLike) -> Array:
        """g(q)."""
    def nle(self, q: ArrayLike, qd: ArrayLike) -> Array:
        """c(q, qd) + g(q)."""
    @property
    def n_dof(self) -> int: ...
    @property
    def joint_names(self) -> list[str]: ...
    @property
    def base_link(self) -> str: ...
    @property
    def gravity_vector(self) -> list[float]: ...

def train(
    dataset: Dataset,
    callback: Optional[Callable[[int, dict[str, Any]], Optional[bool]]] = None,
    callback_every: int = 1,
    options: str = "{}",
) -> Model:
    """Trains as `delan train`; `options` is the JSON object of a TrainRequest's options."""

def online(options: str = "{}") -> dict[str, Any]:
    """Runs `delan online`; `options` is the JSON object of an OnlineRequest's options."""

def load(path: StrPath) -> Model:
    """Loads a checkpoint directory of `delan train` or Model.save."""

def _model_from_files(files: Mapping[str, bytes]) -> Model: ...
def _dataset_from_state(state: Mapping[str, Any]) -> Dataset: ...
def priors() -> dict[str, dict[str, Any]]:
    """The registered priors: name -> {"about", "settings" (the defaults prior_config= is merged over)}."""

def model_kinds() -> dict[str, dict[str, Any]]:
    """delan, ffnn and the registered baseline kinds: name -> {"about", "settings"}."""

def train_options() -> dict[str, dict[str, Any]]:
    """The keyword arguments delan.train takes: name -> {"default", "help"}."""

def online_options() -> dict[str, dict[str, Any]]:
    """The keyword arguments delan.online takes: name -> {"default", "help"}."""
