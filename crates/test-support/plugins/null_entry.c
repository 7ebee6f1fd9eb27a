/* A plugin whose vtable leaves `reset` NULL: the host must refuse it at
 * load, naming the entry, rather than call through NULL mid-episode. */
#include <stdlib.h>

#include "pvla_executor.h"

static int32_t plugin_create(const char *config_json, void **executor_out, char **error_out) {
    (void)config_json;
    (void)error_out;
    *executor_out = malloc(1);
    return PVLA_STATUS_OK;
}

static int32_t plugin_describe(void *executor, char **out) {
    (void)executor;
    *out = NULL;
    return PVLA_STATUS_INTERNAL;
}

static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    (void)executor;
    (void)request;
    *out = NULL;
    return PVLA_STATUS_INTERNAL;
}

static void plugin_destroy(void *executor) { free(executor); }

static void plugin_free_string(char *s) { free(s); }

static const PvlaExecutorVtable VTABLE = {
    plugin_create, plugin_describe, NULL, plugin_execute, plugin_destroy, plugin_free_string,
};

uint32_t pvla_executor_abi_version(void) { return PVLA_EXECUTOR_ABI_VERSION; }

const PvlaExecutorVtable *pvla_executor_vtable(void) { return &VTABLE; }
