# Compile options shared by every skyshade target, applied per target (never directory-wide).
add_library(skyshade_compile_options INTERFACE)
add_library(skyshade::compile_options ALIAS skyshade_compile_options)
target_compile_options(skyshade_compile_options INTERFACE
  -Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion -Wnon-virtual-dtor
  -Wold-style-cast -Wcast-align -Wnull-dereference -Wdouble-promotion -Wformat=2)
if(SKYSHADE_WERROR)
  # GCC 12 at -O3 reports -Wrestrict inside libstdc++'s std::string (GCC bug 105329): a false
  # positive we keep visible but not fatal.
  target_compile_options(skyshade_compile_options INTERFACE -Werror
    $<$<AND:$<CXX_COMPILER_ID:GNU>,$<VERSION_LESS:$<CXX_COMPILER_VERSION>,13>>:-Wno-error=restrict>)
endif()
if(SKYSHADE_FUZZ)
  # Coverage for libFuzzer in every module; the sanitizers turn silent corruption into findings.
  target_compile_options(skyshade_compile_options INTERFACE
    -fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  target_link_options(skyshade_compile_options INTERFACE -fsanitize=address,undefined)
elseif(SKYSHADE_SANITIZE)
  target_compile_options(skyshade_compile_options INTERFACE
    -fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  target_link_options(skyshade_compile_options INTERFACE -fsanitize=address,undefined)
endif()

# Adds a module library with its public include dir, e.g. skyshade_module(calib SOURCES ...).
function(skyshade_module name)
  cmake_parse_arguments(ARG "" "" "SOURCES;PUBLIC_DEPS;PRIVATE_DEPS" ${ARGN})
  add_library(skyshade_${name} ${ARG_SOURCES})
  add_library(skyshade::${name} ALIAS skyshade_${name})
  target_include_directories(skyshade_${name} PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>)
  target_link_libraries(skyshade_${name}
    PUBLIC ${ARG_PUBLIC_DEPS}
    PRIVATE skyshade::compile_options ${ARG_PRIVATE_DEPS})
endfunction()
