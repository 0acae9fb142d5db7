/* Resource locations, file URIs and percent escapes (location.c). */
#ifndef FMUKF_EXPORT_LOCATION_H
#define FMUKF_EXPORT_LOCATION_H

#include <stddef.h>

#include "messages.h"

/* the value of a hexadecimal digit, -1 for another character */
int est_hex_digit(char ch);
/* the file URI of the absolute path `path` into out (cap bytes): 0, else 1 (too long) */
int est_file_uri(const char *path, char *out, size_t cap);
/* the resource folder of the host's location `loc` (is_uri: an FMI 2 URI, else an FMI 3
 * path) into out (cap bytes, absolute, no trailing '/'): 0, else 1 after a message */
int est_resource_root(est_logger *lg, const char *loc, int is_uri, char *out, size_t cap);

#endif
