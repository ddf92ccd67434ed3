"""Pure physical laws: bond adhesion, capillary force, upscaling (docs/model.md §5–§6)."""

from ._bond import bond_force as bond_force
from ._bond import capillary_force as capillary_force
from ._bond import cemented_excess as cemented_excess
from ._bond import empirical_index as empirical_index
from ._bond import smooth_heaviside as smooth_heaviside
from ._drying import D_LAWS as D_LAWS
from ._drying import DryingMap as DryingMap
from ._drying import check_drying as check_drying
from ._drying import drive_ratio as drive_ratio
from ._drying import evaporation_flux as evaporation_flux
from ._drying import p_sat_pa as p_sat_pa
from ._drying import vapour_diffusivity as vapour_diffusivity
from ._drying import vapour_transport_ratio as vapour_transport_ratio
from ._drying import water_activity_nacl as water_activity_nacl
from ._upscaling import mean_capillary_force as mean_capillary_force
from ._upscaling import sigma_from_load_kPa as sigma_from_load_kPa
from ._upscaling import sigma_L_kPa as sigma_L_kPa
from ._upscaling import upscaling_prefactor as upscaling_prefactor
