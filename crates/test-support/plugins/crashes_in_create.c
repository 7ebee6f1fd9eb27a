/* A plugin that dies of SIGSEGV while it is created: a host that loads it
 * in process goes down with it, so `pvla check` probes it in a child. */
#include <signal.h>

#define PLUGIN_OWN_CREATE
#include "common.h"

static int32_t plugin_create(const char *config_json, void **executor_out, char **error_out) {
    (void)config_json;
    (void)executor_out;
    (void)error_out;
    raise(SIGSEGV);
    return PVLA_STATUS_INTERNAL;
}

DESCRIBE_NAMED("crashes-in-create")

EXECUTE_ANSWERS("{\"done\":true}")
