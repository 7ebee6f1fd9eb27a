/* A plugin built for executor ABI version 1. Its vtable function aborts, so a
 * host that calls it after reading the version is caught by the crash. */
#include <stdlib.h>

#include "pvla_executor.h"

uint32_t pvla_executor_abi_version(void) { return 1u; }

const PvlaExecutorVtable *pvla_executor_vtable(void) { abort(); }
