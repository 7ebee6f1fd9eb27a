/* host_string.h: the one helper both example plugins share. Every string a
 * plugin returns through `out` belongs to the plugin until the host hands
 * it back to the vtable's `free_string`, so it is malloc'd here and freed
 * there with free(). Keep this file next to the plugin's .c file: it is
 * found by the #include "..." beside it, with no extra -I.
 */
#ifndef PVLA_EXAMPLE_HOST_STRING_H
#define PVLA_EXAMPLE_HOST_STRING_H

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>

/* A malloc'd, printf-formatted string for the host (NULL if out of memory,
 * which the host reports as a broken call rather than crashing). */
static char *format_string(const char *format, ...) {
    va_list args;
    va_start(args, format);
    int length = vsnprintf(NULL, 0, format, args);
    va_end(args);
    if (length < 0) {
        return NULL;
    }
    char *text = malloc((size_t)length + 1);
    if (text == NULL) {
        return NULL;
    }
    va_start(args, format);
    vsnprintf(text, (size_t)length + 1, format, args);
    va_end(args);
    return text;
}

#endif
