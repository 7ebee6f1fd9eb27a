/* A plugin that dies of SIGSEGV while it is created: a host that loads it
 * in process goes down with it, so `pvla check` probes it in a child. */
#include <signal.h>
#include <stdlib.h>

#include "pvla_executor.h"

static int32_t plugin_create(const char *config_json, void **executor_out, char **error_out) {
    (void)config_json;
    (void)executor_out;
    (void)error_out;
    raise(SIGSEGV);
    return PVLA_STATUS_INTERNAL;
}

static int32_t plugin_describe(void *executor, char **out) {
    (void)executor;
    *out = NULL;
    return PVLA_STATUS_INTERNAL;
}

static int32_t plugin_reset(void *executor, const char *episode_json, char **out) {
    (void)executor;
    (void)episode_json;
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
    plugin_create, plugin_describe, plugin_reset, plugin_execute, plugin_destroy, plugin_free_string,
};

uint32_t pvla_executor_abi_version(void) { return PVLA_EXECUTOR_ABI_VERSION; }

const PvlaExecutorVtable *pvla_executor_vtable(void) { return &VTABLE; }
