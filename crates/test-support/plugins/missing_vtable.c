/* A plugin that exports its version but forgot pvla_executor_vtable. */
#include "pvla_executor.h"

uint32_t pvla_executor_abi_version(void) { return PVLA_EXECUTOR_ABI_VERSION; }
