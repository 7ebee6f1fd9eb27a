/* A plugin whose vtable leaves `reset` NULL: the host must refuse it at
 * load, naming the entry, rather than call through NULL mid-episode. */
#define PLUGIN_RESET_NULL
#include "common.h"

DESCRIBE_NAMED("null-entry")

EXECUTE_ANSWERS("{\"done\":true}")
