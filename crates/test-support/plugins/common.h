/* The parts every broken test plugin shares: a handle holding nothing,
 * malloc'd strings, and the two exports. A plugin defines its own
 * describe and execute and includes this after them (and its own create,
 * after defining PLUGIN_OWN_CREATE; PLUGIN_RESET_NULL leaves the vtable's
 * reset entry NULL). DESCRIPTION_TAIL is
 * the rest of a v2 executor description after its name; DESCRIBE_NAMED and
 * EXECUTE_ANSWERS write the usual describe and execute. */
#include <stdlib.h>
#include <string.h>

#include "pvla_executor.h"

#define DESCRIPTION_TAIL ",\"version\":\"0.1.0\",\"schema_version\":2,\"kind\":\"planner\"," \
    "\"slots\":[{\"slot\":\"pick\",\"kind\":\"point\"}],\"commands\":[\"gripper\"]}"

static char *copy_string(const char *s) {
    char *copy = malloc(strlen(s) + 1);
    if (copy != NULL) strcpy(copy, s);
    return copy;
}

#ifndef PLUGIN_OWN_CREATE
static int32_t plugin_create(const char *config_json, void **executor_out, char **error_out) {
    (void)config_json;
    (void)error_out;
    *executor_out = malloc(1);
    return PVLA_STATUS_OK;
}
#else
static int32_t plugin_create(const char *config_json, void **executor_out, char **error_out);
#endif

#ifndef PLUGIN_RESET_NULL
static int32_t plugin_reset(void *executor, const char *episode_json, char **out) {
    (void)executor;
    (void)episode_json;
    *out = copy_string("{}");
    return PVLA_STATUS_OK;
}
#define PLUGIN_RESET_ENTRY plugin_reset
#else
/* A vtable whose `reset` is NULL, which the host must refuse at load. */
#define PLUGIN_RESET_ENTRY NULL
#endif

static void plugin_destroy(void *executor) { free(executor); }

static void plugin_free_string(char *s) { free(s); }

static int32_t plugin_describe(void *executor, char **out);
static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request, char **out);

/* DESCRIBE_NAMED("x"): plugin_describe answering a valid description of an
 * executor named "x" (name, then DESCRIPTION_TAIL). */
#define DESCRIBE_NAMED(NAME)                                               \
    static int32_t plugin_describe(void *executor, char **out) {           \
        (void)executor;                                                    \
        *out = copy_string("{\"name\":\"" NAME "\"" DESCRIPTION_TAIL);     \
        return PVLA_STATUS_OK;                                             \
    }

/* EXECUTE_ANSWERS("{...}"): plugin_execute answering the same JSON to every
 * request, whatever it holds. */
#define EXECUTE_ANSWERS(JSON)                                                               \
    static int32_t plugin_execute(void *executor, const PvlaExecuteRequest *request,        \
                                  char **out) {                                             \
        (void)executor;                                                                     \
        (void)request;                                                                      \
        *out = copy_string(JSON);                                                           \
        return PVLA_STATUS_OK;                                                              \
    }

static const PvlaExecutorVtable VTABLE = {
    plugin_create, plugin_describe, PLUGIN_RESET_ENTRY, plugin_execute, plugin_destroy, plugin_free_string,
};

uint32_t pvla_executor_abi_version(void) { return PVLA_EXECUTOR_ABI_VERSION; }

const PvlaExecutorVtable *pvla_executor_vtable(void) { return &VTABLE; }
